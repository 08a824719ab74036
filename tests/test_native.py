"""Native code for the NLP's interval Functions (`testbed.optimal.native`): the same bits as
CasADi's virtual machine, the same optimum, a disk cache, and a fallback where no compiler works."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from conftest import CONFIGS
from testbed.optimal import native
from testbed.optimal.launch import make_spec
from testbed.optimal.ocp import Collocation, build_ocp


@pytest.fixture(scope="module")
def bsa_cal():
    from testbed import compile_file

    return compile_file(CONFIGS / "bsa.tb", params="calibrated")


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """A process state with nothing compiled or loaded yet, and an empty cache folder."""
    monkeypatch.setenv("TESTBED_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(native, "_LOADED", {})
    monkeypatch.setattr(native, "_STATE", {"compiler": None, "failure": None, "compiled": 0, "loaded": 0,
                                           "scratch": None})
    return tmp_path / "cache" / "native"


def _blocks(model, spec):
    return build_ocp(model, spec, mapped=True)._structure[0]


SPEC = dict(tf=0.6, collocation=(Collocation("radau", 3, 5), Collocation("radau", 3, 9)))


def test_native_functions_give_the_virtual_machines_bits(bsa_cal, fresh, monkeypatch):
    """Each phase's rows, Jacobian and Hessian nonzeros, compiled, equal the values of the same
    NLP built without native code (CasADi's virtual machine on its SX Functions) exactly (no
    fused multiply-adds, the same operations in the same order) at seeded random points, and
    are kept on disk under their source's hash."""
    spec = make_spec(("BRK", "SEA"), **SPEC)
    blocks = _blocks(bsa_cal, spec)
    if native._STATE["failure"]:
        pytest.skip(f"no native code here: {native.status()}")
    assert native._STATE["compiled"] == len(blocks) and len(list(fresh.glob("*.so"))) == len(blocks)
    monkeypatch.setenv("TESTBED_NATIVE", "0")
    plain = _blocks(bsa_cal, spec)
    rng = np.random.default_rng(5)
    p0 = bsa_cal.p0()
    for b, vm in zip(blocks, plain):
        assert b.rows_fn.class_name() == "External" and vm.jac.class_name() == "SXFunction"
        X, u, T = (rng.normal(size=b.fn.size_in(i)) for i in range(3))
        z = np.concatenate([X.ravel(order="F"), u.ravel(), T.ravel()])
        mu = rng.normal(size=b.fn.size1_out(0))
        for _ in range(5):
            p = p0 * rng.uniform(0.5, 1.5, p0.size)
            pairs = ((vm.rows_fn(X, u, T, p), b.rows_fn(X, u, T, p)), (vm.jac(z, p), b.jac(z, p)),
                     (vm.hess(z, p, mu), b.hess(z, p, mu)))
            for a, c in pairs:
                assert np.array_equal(np.array(a), np.array(c))


def test_a_second_build_loads_what_the_first_compiled(bsa_cal, fresh, monkeypatch):
    """A library compiled once is loaded from the folder by a later process (here: the state of
    a new process, with the folder kept) without running the compiler again."""
    spec = make_spec(("BRK", "SEA"), **SPEC)
    _blocks(bsa_cal, spec)
    if native._STATE["failure"]:
        pytest.skip(f"no native code here: {native.status()}")
    files = sorted(fresh.glob("*.so"))
    monkeypatch.setattr(native, "_LOADED", {})
    monkeypatch.setattr(native, "_STATE", {"compiler": None, "failure": None, "compiled": 0, "loaded": 0,
                                           "scratch": None})
    monkeypatch.setenv("CC", "/nonexistent/cc")  # would fail if it ran
    blocks = _blocks(bsa_cal, spec)
    assert native._STATE["compiled"] == 0 and native._STATE["loaded"] == len(blocks)
    assert all(b.rows_fn.class_name() == "External" for b in blocks)
    assert sorted(fresh.glob("*.so")) == files


def test_without_a_compiler_the_virtual_machine_solves_to_the_same_optimum(bsa_cal, fresh, monkeypatch):
    """No working C compiler: the Functions stay SX, `status` says why, and a solve from the
    same guess takes the same Ipopt iterations to the same objective as with native code."""
    spec = make_spec(("BRK", "SEA"), **SPEC)
    fast = build_ocp(bsa_cal, spec, mapped=True)
    monkeypatch.setattr(native, "_LOADED", {})
    monkeypatch.setattr(native, "_STATE", {"compiler": None, "failure": None, "compiled": 0, "loaded": 0,
                                           "scratch": None})
    monkeypatch.setenv("TESTBED_CACHE", "0")
    monkeypatch.setenv("CC", "false")  # a compiler that always fails
    slow = build_ocp(bsa_cal, spec, mapped=True)
    assert all(b.rows_fn.class_name() == "SXFunction" for b in slow._structure[0])
    assert "unavailable" in native.status() and "false failed" in native.status()
    from testbed.optimal.globalize import rollout_starts

    guess = rollout_starts(bsa_cal, fast.params(None), spec, n_max=1)[0].phases
    a, b = fast.solve(None, guess, variant="fast"), slow.solve(None, guess, variant="fast")
    assert a.status == b.status and a.iterations == b.iterations
    assert a.objective == b.objective and np.array_equal(a.w, b.w)


def test_native_code_can_be_turned_off(bsa_cal, fresh, monkeypatch):
    monkeypatch.setenv("TESTBED_NATIVE", "0")
    blocks = _blocks(bsa_cal, make_spec(("BRK", "SEA"), **SPEC))
    assert all(b.rows_fn.class_name() == "SXFunction" for b in blocks)
    assert native._STATE["compiled"] == 0 and "off" in native.status()


def test_a_damaged_library_in_the_folder_is_compiled_again(bsa_cal, fresh):
    """A file in the folder that does not load (a disk filled while it was written elsewhere, say)
    is compiled again by the next process that needs it, which then runs native code."""
    import os
    import subprocess
    import sys

    spec = make_spec(("BRK", "SEA"), **SPEC)
    _blocks(bsa_cal, spec)
    if native._STATE["failure"]:
        pytest.skip(f"no native code here: {native.status()}")
    for f in fresh.glob("*.so"):  # a new file in its place (the loaded one is mapped: never written)
        bad = f.with_suffix(".bad")
        bad.write_bytes(b"not a library")
        bad.replace(f)
    script = (
        "from testbed import compile_file\n"
        "from testbed.optimal import native\n"
        "from testbed.optimal.launch import make_spec\n"
        "from testbed.optimal.ocp import Collocation, build_ocp\n"
        f"m = compile_file({str(CONFIGS / 'bsa.tb')!r}, params='calibrated')\n"
        "cols = (Collocation('radau', 3, 5), Collocation('radau', 3, 9))\n"
        "o = build_ocp(m, make_spec(('BRK', 'SEA'), tf=0.6, collocation=cols), mapped=True)\n"
        "print(native._STATE['compiled'], native._STATE['failure'],\n"
        "      all(b.rows_fn.class_name() == 'External' for b in o._structure[0]))\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=dict(os.environ),
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2", "None", "True"]
    assert all(f.read_bytes() != b"not a library" for f in fresh.glob("*.so"))


def test_the_phases_of_an_nlp_compile_side_by_side(bsa_cal, fresh, monkeypatch):
    """Every phase's compiler starts before the first is waited for (an arm's first throw: 7
    libraries of 0.7 s each), and the blocks are then the same native Functions as one by one."""
    events = []
    real = native._Compile

    class Recorded(real):
        def __init__(self, key, source):
            super().__init__(key, source)
            events.append(("start", key))

        def result(self):
            events.append(("wait", self.library.stem))
            return super().result()

    monkeypatch.setattr(native, "_Compile", Recorded)
    blocks = _blocks(bsa_cal, make_spec(("BRK", "SEA"), **SPEC))
    if native._STATE["failure"]:
        pytest.skip(f"no native code here: {native.status()}")
    assert [e for e, _ in events] == ["start", "start", "wait", "wait"]
    assert {k for _, k in events} == {f.stem for f in fresh.glob("*.so")} and len(list(fresh.glob("*.so"))) == 2
    assert all(b.rows_fn.class_name() == "External" for b in blocks)
    monkeypatch.setattr(native, "_LOADED", {})
    again = _blocks(bsa_cal, make_spec(("BRK", "SEA"), **SPEC))  # loaded from the folder: nothing compiled
    assert len(events) == 4 and native._STATE["compiled"] == 2
    rng = np.random.default_rng(5)
    for a, b in zip(blocks, again):
        args = [rng.normal(size=a.rows_fn.size_in(i)) for i in range(a.rows_fn.n_in())]
        assert np.array_equal(np.array(a.rows_fn(*args)), np.array(b.rows_fn(*args)))


def test_a_library_cut_short_in_the_cache_is_compiled_again(tmp_path):
    """A truncated library in the native cache (a full disk, an interrupted copy) had crashed every
    run with SIGBUS inside the loader (exit 135, no message): it is now found whole or compiled
    again, in a separate process so a crash would fail this test rather than the suite."""
    import subprocess
    import sys

    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path), "TESTBED_CACHE_DIR": str(tmp_path / "models")}
    cmd = [sys.executable, "-m", "testbed", "solve", str(CONFIGS / "sea.tb"), "--sequence", "SEA", "--tf", "0.3",
           "--no-refine", "--json"]
    first = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert first.returncode == 0, first.stderr
    libs = list((tmp_path / "models" / "native").glob("*.so"))
    assert libs
    for lib in libs:
        os.truncate(lib, 10000)
    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["objective"] == json.loads(first.stdout)["objective"]
