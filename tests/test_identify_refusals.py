"""compare, identify and experiment: results that must not depend on how a log is written,
parameters the data do not see, and requests that are refused with a clear message (exit 2)
instead of an internal error or an ignored flag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import CONFIGS
from testbed.errors import DataError, RequestError
from testbed.identify.data import Run, read_run, write_run
from testbed.identify.replay import Replayer, schedule

BSA = "M-S-B-C-L"
BSA_TB = str(CONFIGS / "bsa.tb")


@pytest.fixture(scope="module")
def cal():
    import testbed

    return testbed.compile_text(BSA, params="calibrated")


def _launch(model, offset=0.0, dtype=float):
    """STG -> SEA as `solve --csv` exports it: the clutch engage commanded 23 ms and the brake
    release 22 ms before one instant (the calibrated delays), one sample apart."""
    n = 300
    t = (offset + np.arange(n) / 1000.0).astype(dtype).astype(float)
    k = np.arange(n)
    u = np.where(k < 150, 1.0, -1.0)
    cmds = {"B": (k < 178).astype(int), "C": (k >= 177).astype(int)}
    return Run("launch", t, u, cmds, {}, 1000.0)


def _measured(model, run, channels=("theta", "q", "q_dot"), noise=0.0):
    x0 = np.zeros(model.nx)
    x0[model.link_angle_index] = math.radians(30)
    rep = Replayer(model).replay(run, model.p0(), x0=x0, channels=channels)
    rng = np.random.default_rng(0)
    return Run(run.path, run.t, run.u, run.commands,
               {c: y + noise * rng.standard_normal(len(y)) for c, y in rep.channels.items()}, run.rate)


# --- 1. the time origin and the time stamps' precision -----------------------------------


@pytest.mark.parametrize("offset, dtype", [(0.5, float), (5.0, float), (100.0, float), (5.0, np.float32)])
def test_the_replay_does_not_depend_on_the_time_origin(cal, offset, dtype):
    """Shifted by 5 s, the engage at t[177] + 0.023 and the release at t[178] + 0.022 had fallen
    in two sample intervals by round-off, and the link was caught in BRK for a sample: q RMS
    0.038 rad instead of 1.7e-4 in `compare` of a launch export, final speed -5.15 for -5.40."""
    base = _launch(cal)
    moved = _launch(cal, offset, dtype)
    s0, s1 = schedule(cal, base, cal.p0()), schedule(cal, moved, cal.p0())
    assert [(e.switch, e.engage, e.step) for e in s1.events] == [(e.switch, e.engage, e.step) for e in s0.events]
    assert len({e.step for e in s1.events}) == 1 and len({e.time for e in s1.events}) == 1  # one instant
    np.testing.assert_array_equal(s1.mode_new, s0.mode_new)
    np.testing.assert_allclose(s1.frac, s0.frac, atol=1e-6)
    x0 = np.zeros(cal.nx)
    x0[cal.link_angle_index] = math.radians(30)
    rep = Replayer(cal)
    a = rep.replay(base, cal.p0(), x0=x0, channels=("q", "q_dot"))
    b = rep.replay(moved, cal.p0(), x0=x0, channels=("q", "q_dot"))
    np.testing.assert_allclose(b.channels["q"], a.channels["q"], atol=1e-5)
    assert b.channels["q_dot"][-1] == pytest.approx(a.channels["q_dot"][-1], abs=1e-3)


# --- 2. a parameter the data do not depend on -------------------------------------------


def test_an_unseen_parameter_keeps_its_start_value_and_is_not_written_as_an_estimate(cal, tmp_path, capsys):
    """`identify --fit L.L,B.delay_engage` on a run whose brake never engages reported
    `0.022 -> 5.2141 s NOT IDENTIFIABLE` and `-o` wrote 5.214 s into the parameter set."""
    import testbed
    from testbed.cli import main
    from testbed.identify.fit import fit, library_bounds

    # with encoder noise the optimizer had moved the zero column freely (to 15.65 s here)
    run = _measured(cal, _launch(cal), channels=("theta", "q", "q_dot", "tau_s_S"), noise=1e-3)
    res = fit(cal, [run], ["L.L", "B.delay_engage"], bounds=library_bounds(cal, BSA))
    assert res.estimate[1] == 0.022 and res.p[cal.param_index("B.delay_engage")] == 0.022
    assert res.frozen == [False, True] and res.frozen_names == ["B.delay_engage"]
    assert not res.identifiable[1] and "do not depend" in res.reasons[1] and math.isinf(res.std_error[1])
    assert res.estimate[0] == pytest.approx(0.052, rel=1e-3) and res.identifiable[0]
    assert res.to_dict()["parameters"][1]["fitted"] is False
    log = write_run(run, cal, tmp_path / "launch.csv")
    out = tmp_path / "fitted.yaml"
    assert main(["identify", BSA_TB, "--data", str(log), "--params", "calibrated", "--fit", "L.L,B.delay_engage",
                 "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "kept at its start value" in cap.out and "B.delay_engage: not fitted" not in cap.out
    assert "do not depend on B.delay_engage: not fitted, kept at the start value" in cap.err
    text = out.read_text()
    assert "delay_engage: 0.022 s  # start value, not identified" in text, text
    assert "B.delay_engage = 0.022 s  NOT FITTED" in text
    again = testbed.compile_file(BSA_TB, params=str(out))
    assert again.p0()[cal.param_index("B.delay_engage")] == 0.022
    assert again.p0()[cal.param_index("L.L")] == pytest.approx(0.052, rel=1e-3)


def test_a_fit_of_nothing_the_data_see_fits_nothing(cal):
    from testbed.identify.fit import fit

    run = _measured(cal, _launch(cal))
    res = fit(cal, [run], ["B.delay_engage"])
    assert res.frozen == [True] and res.iterations == 0 and res.status.startswith("nothing fitted")
    assert res.estimate[0] == 0.022 and np.array_equal(res.p, cal.p0())


# --- 3. a .mat file whose vectors differ in length ------------------------------------------


def test_mat_vectors_of_different_lengths_are_named(cal, tmp_path, capsys):
    """Had been `operands could not be broadcast`, an internal error."""
    from scipy.io import savemat

    from testbed.cli import main

    t = np.arange(40) / 1000.0
    f = tmp_path / "r.mat"
    savemat(str(f), {"t": t, "u": 0 * t, "cmd_B": 0 * t[:39], "cmd_C": 1 + 0 * t, "q": t[:30],
                     "unused": t[:5]})
    with pytest.raises(DataError) as err:
        read_run(f, cal)
    msg = str(err.value)
    assert str(f) in msg and "'t' has 40 samples" in msg and "'cmd_B' has 39" in msg and "'q' has 30" in msg
    assert "unused" not in msg  # a variable testbed does not read may have any length
    assert main(["compare", BSA_TB, "--data", str(f)]) == 2
    err2 = capsys.readouterr().err
    assert "the vectors differ in length" in err2 and "Traceback" not in err2


# --- 4. what -o writes ---------------------------------------------------------------------


def test_runs_are_written_as_real_mat_files_and_csv_with_one_line_ending(cal, tmp_path, capsys):
    """`-o x.mat` had written CSV text under a .mat name (testbed could not read it back);
    the CSV mixed LF comment lines with CRLF rows."""
    from testbed.cli import main

    plan_mat, plan_csv = tmp_path / "plan.mat", tmp_path / "plan.csv"
    assert main(["experiment", "hysteresis", BSA_TB, "--cycles", "1", "-o", str(plan_mat)]) == 0
    assert main(["experiment", "hysteresis", BSA_TB, "--cycles", "1", "-o", str(plan_csv)]) == 0
    capsys.readouterr()
    assert b"\r" not in plan_csv.read_bytes() and plan_csv.read_text().startswith("# testbed experiment")
    a, b = (read_run(f, cal, require_measured=False) for f in (plan_mat, plan_csv))
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.commands["B"], b.commands["B"])
    np.testing.assert_allclose(a.t, b.t, rtol=1e-15)
    log = write_run(_measured(cal, _launch(cal)), cal, tmp_path / "log.csv")
    sim = tmp_path / "sim.mat"
    assert main(["compare", BSA_TB, "--data", str(log), "--params", "calibrated", "-o", str(sim)]) == 0
    capsys.readouterr()
    assert max(read_run(sim, cal).measured["q"] - read_run(log, cal).measured["q"]) < 1e-9
    for argv in (["experiment", "delay", BSA_TB, "-o", str(tmp_path / "plan.txt")],
                 ["compare", BSA_TB, "--data", str(log), "-o", str(tmp_path / "sim.txt")]):
        assert main(argv) == 2
        assert "a run is written as CSV (.csv) or MATLAB (.mat)" in capsys.readouterr().err
    assert not (tmp_path / "plan.txt").exists() and not (tmp_path / "sim.txt").exists()


# --- 5. experiment options and rates -----------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["experiment", "delay", "{bsa}", "--speed", "3"], "--speed is for the hysteresis experiment only; "
                                                       "the delay experiment does not use it"),
    (["experiment", "friction", "{bsa}", "--cycles", "3"], "--cycles is for the hysteresis experiment only; "
                                                          "the friction experiment does not use it"),
    (["experiment", "delay", "{bsa}", "--rate", "1e6"], "a plan's command rate must be between 100 Hz and 100000 Hz"),
    (["experiment", "hysteresis", "{bsa}", "--rate", "1"], "must be between 100 Hz"),
])
def test_experiment_refuses_what_it_would_ignore_or_not_finish(tmp_path, capsys, argv, message):
    """`experiment delay --speed 3` and `friction --cycles 3` ignored the flag; `--rate 1e6` ran for minutes."""
    from testbed.cli import main

    out = tmp_path / "plan.csv"
    assert main([a.format(bsa=BSA_TB) for a in argv] + ["-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_plan_bounds_its_rate(cal):
    from testbed.identify.plans import plan

    with pytest.raises(RequestError, match="between 100 Hz and 100000 Hz"):
        plan(cal, "delay", rate=1e6)


def test_a_run_reports_the_logs_own_rate(cal, tmp_path, capsys):
    """`compare --rate 1010` on a 1000 Hz log printed "282 samples at 1010 Hz"."""
    from testbed.cli import main

    log = write_run(_measured(cal, _launch(cal)), cal, tmp_path / "log.csv")
    assert read_run(log, cal, rate=1010).rate == pytest.approx(1000.0, rel=1e-9)
    assert read_run(log, cal).rate == 1000.0
    assert main(["compare", BSA_TB, "--data", str(log), "--params", "calibrated", "--rate", "1010"]) == 0
    out = capsys.readouterr().out
    assert "samples at 1000 Hz" in out and "1010" not in out


# --- 6. delimiters and columns -------------------------------------------------------------


@pytest.mark.parametrize("delim, what", [(";", "';'"), ("\t", "a tab")])
def test_a_log_with_another_delimiter_says_so(cal, tmp_path, delim, what):
    """Had been `no column 't' for time; columns: t [s];mode;cmd_B;...`."""
    rows = ["t [s]", "u [rad/s]", "cmd_B", "cmd_C", "q [rad]"]
    text = delim.join(rows) + "\n" + "".join(delim.join([f"{k / 1000}", "0", "0", "1", "0"]) + "\n" for k in range(5))
    f = tmp_path / "run.csv"
    f.write_text(text)
    with pytest.raises(DataError) as err:
        read_run(f, cal)
    assert f"{f}:1: the file seems to use {what} as its delimiter" in str(err.value)
    assert "comma-separated" in str(err.value)


def test_one_file_column_for_two_names_is_refused(cal, tmp_path, capsys):
    """`--columns cmd_B=brake,cmd_C=brake` read one column for both switches, unsaid."""
    from testbed.cli import main

    f = tmp_path / "run.csv"
    f.write_text("t,u,brake,q\n" + "".join(f"{k / 1000},0,0,0\n" for k in range(5)))
    with pytest.raises(DataError, match="column 'brake' is mapped to both cmd_B and cmd_C"):
        read_run(f, cal, columns="cmd_B=brake,cmd_C=brake [1]")
    assert main(["compare", BSA_TB, "--data", str(f), "--columns", "cmd_B=brake,cmd_C=brake"]) == 2
    assert "map each file column to one name" in capsys.readouterr().err
