"""`testbed compile`: tables, JSON, LaTeX, written files."""

import json
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from testbed.cli import main

from conftest import CONFIGS


def test_compile_prints_bodies_and_modes(capsys):
    assert main(["compile", str(CONFIGS / "bsa.tb")]) == 0
    out = capsys.readouterr().out
    assert "J_s" in out and "S.S_o + S.T_i + S.T_o + B.B + C.C_i" in out
    for line in ("DEC   none", "SEA   C", "STG   B", "BRK   B+C"):
        assert line in out
    assert "[+1 +0; +1 -1]" in out
    assert "B       brake   J_s to frame" in out  # a single joint's brake holds its body to the frame


def test_compile_prints_an_arm_whose_brakes_hold_to_the_joint_housing(capsys):
    """An arm's coordinates are relative to each joint's housing (the elbow's sits on the upper link)."""
    assert main(["compile", str(CONFIGS / "arm2_bsa.tb")]) == 0
    out = capsys.readouterr().out
    switches = out.split("\nswitches\n", 1)[1].split("\n\n", 1)[0].splitlines()[2:]
    rows = {line.split()[0]: [c.strip() for c in line.split(None, 2)[1:]] for line in switches}
    assert set(rows) == {"shoulder.B", "shoulder.C", "elbow.B", "elbow.C"}
    for joint in ("shoulder", "elbow"):
        assert rows[f"{joint}.B"] == ["brake", f"J_{joint}.s to housing"]
        assert rows[f"{joint}.C"] == ["clutch", f"J_{joint}.s to J_{joint}.l"]
    assert "frame" not in "\n".join(switches)


def test_compile_json_is_the_model_description(capsys):
    assert main(["compile", str(CONFIGS / "bsa.tb"), "--json", "--params", "calibrated"]) == 0
    desc = json.loads(capsys.readouterr().out)
    assert desc["states"] == ["theta", "psi", "q", "psi_dot", "q_dot"]
    assert desc["controls"] == ["u"]
    params = {p["name"]: p for p in desc["parameters"]}
    assert params["L.L"]["value"] == pytest.approx(0.052) and params["L.L"]["unit"] == "kg*m^2"
    assert params["S.K"]["unit"] == "N*m/rad"
    assert [m["name"] for m in desc["modes"]] == ["DEC", "SEA", "STG", "BRK"]
    assert desc["modes"][3]["constraint_matrix"] == [[1, 0], [1, -1]]
    assert desc["bodies"][1]["parts"] == ["S.S_o", "S.T_i", "S.T_o", "B.B", "C.C_i"]


def test_compile_output_dir_round_trips(tmp_path, capsys):
    out = tmp_path / "bsa"
    assert main(["compile", str(CONFIGS / "bsa.tb"), "-o", str(out)]) == 0
    desc = json.loads((out / "model.json").read_text())
    p = np.array([q["value"] for q in desc["parameters"]])
    from testbed import compile_file

    model = compile_file(CONFIGS / "bsa.tb")
    rng = np.random.default_rng(0)
    for mode in desc["modes"]:
        for kind in ("f", "lambda", "g"):
            loaded = ca.Function.load(str(out / f"{kind}_{mode['name']}.casadi"))
            x = rng.normal(size=5)
            args = [x, 0.3, p] if kind != "g" else [x, p]
            np.testing.assert_array_equal(
                ca.DM(loaded(*args)).full(), ca.DM(model.functions[f"{kind}_{mode['name']}"](*args)).full()
            )
    assert (out / "model.tex").read_text().startswith("% testbed model")


def test_output_dir_refuses_foreign_files(tmp_path, capsys):
    out = tmp_path / "d"
    out.mkdir()
    (out / "model.json").write_text("mine")
    assert main(["compile", str(CONFIGS / "sea.tb"), "-o", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "model.json").read_text() == "mine"
    assert main(["compile", str(CONFIGS / "sea.tb"), "-o", str(out), "--force"]) == 0
    # files testbed wrote itself may be rewritten without --force
    assert main(["compile", str(CONFIGS / "sea.tb"), "-o", str(out)]) == 0


def test_compile_is_deterministic(tmp_path):
    """Two separate processes give byte-identical model.json/model.tex and equal functions."""
    for k in range(2):
        subprocess.run([sys.executable, "-m", "testbed", "compile", str(CONFIGS / "two_springs.tb"), "-o",
                        str(tmp_path / f"o{k}")], check=True, capture_output=True, env={**__import__("os").environ, "PYTHONHASHSEED": str(k)})
    for name in ("model.json", "model.tex"):
        assert (tmp_path / "o0" / name).read_bytes() == (tmp_path / "o1" / name).read_bytes()
    desc = json.loads((tmp_path / "o0" / "model.json").read_text())
    p = np.array([q["value"] for q in desc["parameters"]])
    x = np.linspace(-1, 1, len(desc["states"]))
    for fname in desc["functions"]:
        f0, f1 = (ca.Function.load(str(tmp_path / f"o{k}" / f"{fname}.casadi")) for k in range(2))
        args = [x, 0.3, p] if f0.n_in() == 3 else [x, p]
        for a, b in zip(f0.call(args), f1.call(args)):
            np.testing.assert_array_equal(ca.DM(a).full(), ca.DM(b).full())


def test_latex_flag(capsys):
    assert main(["compile", str(CONFIGS / "bsa.tb"), "--latex"]) == 0
    out = capsys.readouterr().out
    assert r"\begin{align*}" in out and r"C_{\mathrm{BRK}}" in out


def test_console_entry_point_runs_without_traceback(tmp_path):
    bad = tmp_path / "bad.tb"
    bad.write_text("M-S-Q-L\n")
    proc = subprocess.run([sys.executable, "-m", "testbed", "compile", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"{bad}:1:5: error: unknown module or instance 'Q'")
    assert "Traceback" not in proc.stderr


def test_generated_c_equals_casadi(tmp_path):
    import shutil

    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler")
    from testbed import compile_file
    from testbed.compiler.codegen import generate_c

    res = generate_c(compile_file(CONFIGS / "bsa.tb"), tmp_path, check_points=5)
    assert res["so"].exists() and res["max_abs_diff"] < 1e-12


def test_the_c_check_sees_a_nan_on_one_side(tmp_path, monkeypatch, capsys):
    """`max(0.0, nan)` is 0.0: a compiled model.so whose functions returned NaN had passed the check
    ("equal CasADi's to 0.0e+00"); a NaN or infinity on one side only is now an infinite
    difference and `compile --c` refuses the library."""
    import shutil

    import casadi as ca
    import numpy as np

    from testbed.cli.main import main
    from testbed.compiler.codegen import _difference

    assert _difference(np.array([1.0, np.nan, np.inf]), np.array([1.0, np.nan, np.inf])) == 0.0
    assert _difference(np.array([np.nan]), np.array([0.0])) == np.inf
    assert _difference(np.array([0.0]), np.array([-np.inf])) == np.inf
    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler")
    real = ca.external

    class NaNs:
        def __init__(self, f):
            self.f = f

        def call(self, args):
            return [ca.DM.nan(*np.shape(ca.DM(v).full())) for v in self.f.call(args)]

    monkeypatch.setattr(ca, "external", lambda *a: NaNs(real(*a)))
    assert main(["compile", str(CONFIGS / "bsa.tb"), "-o", str(tmp_path / "out"), "--c"]) != 0
    assert "differ from CasADi's by inf" in capsys.readouterr().err
