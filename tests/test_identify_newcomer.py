"""What a newcomer met in `compare`, `identify` and `experiment`: a parameter set that set two
instances from one's fit, standard errors of unconverged fits, and no ``--library``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import ROOT
from testbed.cli import main

TWO_SPRINGS = "M-S-B-C-S-L\nS2: Spring(input = b)\nL: Link(a = rigid)\n"
DAMPED = ROOT / "examples" / "damped_sea.tb"
DAMPERS = ROOT / "examples" / "damper_library.yaml"


@pytest.fixture(scope="module")
def two_springs(tmp_path_factory):
    """model2.tb (two Spring instances) and a run of it with S1.K = 18.2 instead of 15."""
    import testbed
    from testbed.identify.data import write_run
    from testbed.identify.plans import plan, synthetic_run

    folder = tmp_path_factory.mktemp("two_springs")
    tb = folder / "model2.tb"
    tb.write_text(TWO_SPRINGS)
    m = testbed.compile_file(tb, params="calibrated")
    run = synthetic_run(m, plan(m, "hysteresis", cycles=1), m.p0(**{"S1.K": 18.2}), channels=("theta", "tau_s_S1"),
                        seed=1)
    return tb, write_run(run, m, folder / "run2.csv")


def _k(model, name):
    return float(model.p0()[model.param_index(name)])


# --- 1: `identify -o` for one of two instances of a module type ----------------------------


def test_fit_of_one_of_two_instances_is_not_written_as_the_types_value(two_springs, tmp_path, capsys):
    """`identify model2.tb --fit S1.K -o f.yaml` wrote `Spring: K: 18.2`, which set S2.K too."""
    import testbed

    tb, run = two_springs
    out = tmp_path / "f.yaml"
    code = main(["identify", str(tb), "--data", str(run), "--params", "calibrated", "--fit", "S1.K", "-o", str(out)])
    captured = capsys.readouterr()
    assert code == 2, captured.err
    assert not out.exists()
    assert "S1.K" in captured.out and "18.1" in captured.out  # the fit is shown before the refusal
    err = captured.err
    assert "one value per module type" in err and "both S1 and S2" in err and "nothing written" in err
    (line,) = [ln.strip() for ln in err.splitlines() if ln.strip().startswith("S1: Spring(K = ")]
    assert line.endswith(" N*m/rad)")
    # the line it prints is the fix: in the .tb file it sets S1.K alone
    fixed = testbed.compile_text(TWO_SPRINGS + line + "\n", params="calibrated")
    assert _k(fixed, "S1.K") == pytest.approx(18.2, rel=0.01) and _k(fixed, "S2.K") == 15.0


def test_written_set_changes_only_the_fitted_instance(two_springs, tmp_path, capsys):
    """Where the other instance's value is in the .tb file, the set is written, and loaded back
    it changes the fitted instance only."""
    import testbed

    _, run = two_springs
    tb = tmp_path / "pinned.tb"
    tb.write_text(TWO_SPRINGS.replace("input = b", "input = b, K = 30 N*m/rad"))
    out = tmp_path / "f.yaml"
    assert main(["identify", str(tb), "--data", str(run), "--params", "calibrated", "--fit", "S1.K",
                 "-o", str(out)]) == 0, capsys.readouterr().err
    back = testbed.compile_file(tb, params=str(out))
    assert _k(back, "S1.K") == pytest.approx(18.2, rel=0.01) and _k(back, "S2.K") == 30.0


def test_api_refuses_a_set_that_would_move_the_other_instance(tmp_path):
    import testbed
    from testbed.errors import RequestError
    from testbed.identify.fit import write_parameter_set

    m = testbed.compile_text(TWO_SPRINGS)
    with pytest.raises(RequestError, match=r"S1: Spring\(K = 12.5 N\*m/rad\)"):
        write_parameter_set(m, m.p0(**{"S1.K": 12.5}), tmp_path / "x.yaml", TWO_SPRINGS, "model2.tb",
                            fitted=["S1.K"])
    # an instance the file declares: its declaration with the value added
    text = TWO_SPRINGS.replace("S2: Spring(input = b)", "S2: Spring(input = b, d = 0.1 N*m*s/rad)")
    m2 = testbed.compile_text(text)
    with pytest.raises(RequestError, match=r"S2: Spring\(input = b, d = 0.1 N\*m\*s/rad, K = 9 N\*m/rad\)"):
        write_parameter_set(m2, m2.p0(**{"S2.K": 9.0}), tmp_path / "y.yaml", text, "m.tb", fitted=["S2.K"])
    assert not list(tmp_path.iterdir())
    # both instances at one value: that value for the type is right
    f = write_parameter_set(m, m.p0(**{"S1.K": 12.5, "S2.K": 12.5}), tmp_path / "z.yaml", TWO_SPRINGS,
                            fitted=["S1.K", "S2.K"])
    back = testbed.compile_text(TWO_SPRINGS, params=str(f))
    assert _k(back, "S1.K") == _k(back, "S2.K") == 12.5


# --- 2: standard errors of an unconverged fit, and of a singular JᵀJ -----------------------


def test_unconverged_fit_prints_no_standard_error(two_springs, capsys):
    tb, run = two_springs
    argv = ["identify", str(tb), "--data", str(run), "--params", "calibrated", "--fit", "S1.K", "--max-iterations", "1"]
    assert main(argv) == 3
    (row,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip().startswith("S1.K")]
    assert "n/a" in row and "fit not converged" in row
    assert main(argv + ["--json"]) == 3
    res = json.loads(capsys.readouterr().out)
    assert res["converged"] is False
    (par,) = res["parameters"]
    assert par["std_error"] is None


def test_converged_fit_still_gives_its_standard_error(two_springs, capsys):
    tb, run = two_springs
    assert main(["identify", str(tb), "--data", str(run), "--params", "calibrated", "--fit", "S1.K", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    (par,) = res["parameters"]
    assert res["converged"] is True and 0 < par["std_error"] < 0.1


def test_standard_error_of_a_small_column_is_not_cut_to_zero():
    """Raw Jacobian columns 1e7 apart (their units): pinv of JᵀJ had dropped the small one's
    direction, a standard error of ~1e-31 (printed as 0) for a well-determined parameter."""
    from testbed.identify.fit import _statistics

    q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((50, 2)))
    se, _, ok, why, _ = _statistics(q * [1e7, 1.0], np.array([10.0, 10.0]), np.ones(2), 1.0, ["a", "b"])
    assert se == pytest.approx([1e-7, 1.0]) and ok == [True, True], why
    # two columns that cannot be told apart: no number at all, not 0
    col = q[:, :1]
    se, _, ok, why, _ = _statistics(np.hstack([col, 2 * col]), np.ones(2), np.ones(2), 1.0, ["a", "b"])
    assert all(math.isinf(s) for s in se) and ok == [False, False] and "told apart" in why[0]


# --- 3: --library for compare, identify and experiment --------------------------------------


@pytest.fixture(scope="module")
def damped_run(tmp_path_factory):
    """A run of examples/damped_sea.tb (its own module library) with R.c = 0.03 instead of 0.02."""
    import testbed
    from testbed.identify.data import Run, write_run
    from testbed.identify.replay import Replayer

    m = testbed.compile_file(DAMPED, params="calibrated", libraries=[DAMPERS])
    t = np.arange(501) / 1000.0
    u = np.sin(8 * t)
    sim = Replayer(m).replay(Run("x", t, u, {}, {}, 1000.0), m.p0(**{"R.c": 0.03}))
    run = Run("x", t, u, {}, {c: sim.channels[c] for c in ("q", "tau_s_S")}, 1000.0)
    return write_run(run, m, tmp_path_factory.mktemp("damped") / "damped.csv")


def test_identify_and_compare_take_library(damped_run, tmp_path, capsys):
    out = tmp_path / "fitted.yaml"
    lib = ["--library", str(DAMPERS)]
    assert main(["compare", str(DAMPED), "--data", str(damped_run), "--params", "calibrated", "--json"] + lib) == 0
    before = json.loads(capsys.readouterr().out)["runs"][0]["rms"]["q"]
    assert before > 1e-4  # R.c = 0.02 against the run's 0.03
    assert main(["identify", str(DAMPED), "--data", str(damped_run), "--params", "calibrated", "--fit", "R.c",
                 "-o", str(out), "--json"] + lib) == 0
    (par,) = json.loads(capsys.readouterr().out)["parameters"]
    assert par["estimate"] == pytest.approx(0.03, rel=1e-4)
    assert f"--library {DAMPERS}" in out.read_text()  # the command in the set's header can be run again
    assert main(["compare", str(DAMPED), "--data", str(damped_run), "--params", str(out), "--json"] + lib) == 0
    assert json.loads(capsys.readouterr().out)["runs"][0]["rms"]["q"] < 1e-3 * before


@pytest.mark.parametrize("command", [["compare"], ["identify", "--fit", "R.c"]])
def test_without_library_the_error_is_the_compilers(damped_run, command, capsys):
    argv = [command[0], str(DAMPED), "--data", str(damped_run)] + command[1:]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "unknown module type 'Damper'" in err and "usage:" not in err


def test_experiment_takes_library(tmp_path, capsys):
    tb = tmp_path / "rotary.tb"
    tb.write_text("M-R-S-B-C-L\n")  # a rotary damper on the motor shaft
    plan = tmp_path / "plan.csv"
    assert main(["experiment", "delay", str(tb), "-o", str(plan), "--library", str(DAMPERS)]) == 0
    assert "delay experiment" in capsys.readouterr().out
    text = plan.read_text()
    assert f"--library {DAMPERS}" in text and "cmd_B" in text
    assert main(["experiment", "delay", str(tb), "-o", str(tmp_path / "never.csv")]) == 2
    assert "unknown module or instance 'R'" in capsys.readouterr().err


def test_the_comparison_figure_refuses_what_the_other_figure_writers_refuse(tmp_path):
    """plot_comparisons had no output check (a folder became folder.png, f.txt matplotlib's
    ValueError), unlike every other figure writer."""
    from testbed.errors import OutputError
    from testbed.identify.plot import plot_comparisons

    (tmp_path / "dd").mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        plot_comparisons(None, [], tmp_path / "dd")
    with pytest.raises(OutputError, match="not a file type a figure is written as"):
        plot_comparisons(None, [], tmp_path / "f.txt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dd"]
