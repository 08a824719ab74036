"""testbed.model: the compiled model as data — save, load_model, format version, accessors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, compiled
from testbed.errors import RequestError, UnknownModeError, UnknownParameterError
from testbed.model import FORMAT_VERSION, CasadiModel, MotorSource, SwitchKind, load_model

CHAINS = ["M-S-B-C-L", "M-C-S-L\nS: Spring(input = b)\nM: Motor(source = torque)\nL: Link(a = rigid)"]


def flat(value):
    import casadi as ca

    return ca.DM(value).full().ravel()


@pytest.fixture(scope="module", params=CHAINS, ids=["bsa", "clutched-torque"])
def saved(request, tmp_path_factory):
    model = compiled(request.param).model
    folder = tmp_path_factory.mktemp("model")
    written = model.save(folder)
    return model, folder, written


def test_save_writes_the_description_and_one_file_per_function(saved):
    model, folder, written = saved
    assert written[0] == folder / "model.json"
    assert sorted(p.name for p in written[1:]) == sorted(f"{n}.casadi" for n in model.functions)
    d = json.loads((folder / "model.json").read_text())
    assert d["format_version"] == FORMAT_VERSION and d["motor_source"] == str(model.motor_source)


def test_load_model_gives_the_same_description(saved):
    model, folder, _ = saved
    loaded = load_model(folder)
    assert isinstance(loaded, CasadiModel)
    assert loaded.to_json() == model.to_json()
    assert loaded.motor_source is model.motor_source and isinstance(loaded.motor_source, MotorSource)
    assert all(isinstance(s.kind, SwitchKind) for s in loaded.switches)
    assert (loaded.bodies, loaded.springs, loaded.switches, loaded.modes) == \
        (model.bodies, model.springs, model.switches, model.modes)


def test_load_model_gives_the_same_function_values(saved):
    model, folder, _ = saved
    loaded = load_model(folder)
    rng = np.random.default_rng(11)
    for name, fn in model.functions.items():
        for _ in range(3):
            args = []
            for i in range(fn.n_in()):
                if fn.name_in(i) == "p":
                    args.append(model.p0() * rng.uniform(0.5, 2.0, model.n_params))
                else:
                    args.append(rng.normal(size=fn.size1_in(i)))
            a = fn(*args)
            b = loaded.functions[name](*args)
            a, b = (a, b) if isinstance(a, (list, tuple)) else ([a], [b])
            for va, vb in zip(a, b):
                assert np.array_equal(flat(va), flat(vb))  # the same graph: bit for bit


def test_a_wrong_format_version_is_refused_clearly(saved, tmp_path):
    model, _, _ = saved
    model.save(tmp_path)
    d = json.loads((tmp_path / "model.json").read_text())
    for version in (FORMAT_VERSION + 1, None, "1"):
        d["format_version"] = version
        (tmp_path / "model.json").write_text(json.dumps(d))
        with pytest.raises(RequestError) as info:
            load_model(tmp_path)
        msg = info.value.message
        assert f"model format version {version!r}" in msg and f"reads version {FORMAT_VERSION}" in msg
        assert "testbed compile FILE -o" in msg


@pytest.mark.parametrize("damage", ["no folder", "not json", "missing key", "missing function", "bad kind"])
def test_a_damaged_model_folder_is_a_request_error(damage, saved, tmp_path):
    model, _, _ = saved
    folder = tmp_path / "m"
    if damage != "no folder":
        model.save(folder)
    d = json.loads((folder / "model.json").read_text()) if damage != "no folder" else None
    if damage == "not json":
        (folder / "model.json").write_text("{ not json")
    elif damage == "missing key":
        del d["states"]
        (folder / "model.json").write_text(json.dumps(d))
    elif damage == "missing function":
        os.remove(folder / "f_SEA.casadi")
    elif damage == "bad kind":
        d["motor_source"] = "current"
        (folder / "model.json").write_text(json.dumps(d))
    with pytest.raises(RequestError) as info:
        load_model(folder)
    assert str(folder) in info.value.message


def test_loading_needs_neither_the_parser_nor_sympy(saved):
    """In a fresh interpreter: load and evaluate, and sympy, lark and the compiler stay unimported."""
    model, folder, _ = saved
    code = (
        "import sys, testbed\n"
        f"m = testbed.load_model({str(folder)!r})\n"
        "f = m.f(m.mode_names[-1])\n"
        "print(float(f(m.nx * [0.1], 0.2, m.p0())[0]))\n"
        "bad = sorted(k for k in sys.modules if k.split('.')[0] in ('sympy', 'lark', 'pint')"
        " or k.startswith('testbed.compiler'))\n"
        "print(bad)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=str(ROOT),
                         timeout=120)
    assert out.returncode == 0, out.stderr
    value, bad = out.stdout.strip().splitlines()
    expected = flat(model.f(model.mode_names[-1])(model.nx * [0.1], 0.2, model.p0()))[0]
    assert float(value) == pytest.approx(expected, rel=1e-12)
    assert bad == "[]"


def test_accessors(saved):
    model, _, _ = saved
    assert model.n_params == len(model.parameters) == len(model.p0())
    assert model.nx == len(model.state_names) and model.nu == 1
    k = model.param_index("S.K")
    assert model.param_names[k] == "S.K"
    assert model.p0(**{"S.K": 20.0})[k] == 20.0 and model.p0()[k] == model.parameters[k].value
    with pytest.raises(UnknownParameterError, match="did you mean 'S.K'"):
        model.p0(**{"S.k": 1.0})
    with pytest.raises(UnknownModeError, match="valid modes: "):
        model.mode("NOPE")
    assert model.f("SEA") is model.functions["f_SEA"] and model.lam("SEA") is model.functions["lambda_SEA"]


def test_saved_copy_is_written_once_per_process():
    model = compiled("M-S-B-C-L").model
    first = model.saved_copy()
    assert model.saved_copy() == first and (Path(first) / "model.json").is_file()
    assert load_model(first).to_json() == model.to_json()


def test_parameter_overrides_are_checked_as_a_parameter_set_is():
    """`solve_launch(model, spec, params={"S.K": -5})` had solved a negative spring (2.05 rad/s)
    and L.L = -1 a negative inertia; a NaN had reached Ipopt. The compiler refuses them in a
    parameter set; overrides by name (the API, explore's grids) now too, from the saved model."""
    import math

    import pytest

    from testbed import compile_text, load_model
    from testbed.errors import InvalidValueError

    model = compile_text("M-S-B-C-L", params="calibrated")
    for override, message in (({"S.K": -5.0}, "S.K = -5 N*m/rad: must be > 0 N*m/rad"),
                              ({"L.L": -1.0}, "L.L = -1 kg*m^2: must be >= 0 kg*m^2"),
                              ({"S.K": math.nan}, "S.K = nan: must be finite")):
        with pytest.raises(InvalidValueError) as err:
            model.p0(**override)
        assert str(err.value) == message
    assert model.p0(**{"S.K": 7.0})[model.param_index("S.K")] == 7.0
    loaded = load_model(model.saved_copy())  # the range travels with the saved model (workers load it)
    with pytest.raises(InvalidValueError):
        loaded.p0(**{"S.K": 0.0})
