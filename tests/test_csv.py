"""The 1 kHz trajectory CSV: units in the header, switch-named constraint torques, a `#` header."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from conftest import CONFIGS, compiled


@pytest.fixture(scope="module")
def launch():
    from testbed import compile_file
    from testbed.optimal.launch import make_spec, solve_launch

    model = compile_file(CONFIGS / "bsa.tb", params="calibrated")
    sol = solve_launch(model, make_spec(("BRK", "SEA"), tf=0.3), n_starts=2)
    return model, sol


def _read(path):
    text = path.read_text()
    comments = [line[2:] for line in text.splitlines() if line.startswith("#")]
    rows = list(csv.reader(io.StringIO("\n".join(l for l in text.splitlines() if not l.startswith("#")))))
    return comments, rows[0], rows[1:]


@pytest.mark.parametrize("text", ["M-S-B-C-L", "M-B-S-C-L", "M-S-B-B-C-L", "M-S-B-C-S-L\nS2: Spring(input = b)\nL: Link(a = rigid)",
                                  "M-S-B-C-S-B-C-L\nS2: Spring(input = b)", "M-C-S-B-L\nM: Motor(source = torque)\nS: Spring(input = b)\nL: Link(a = rigid)"])
def test_constraint_rows_agree_with_the_compiler(text):
    """The writer's row -> switch map equals the one the compiler derived (dropped and motor rows too)."""
    from testbed.report.writers import constraint_rows

    c = compiled(text)
    for mode in c.mechanics.modes:
        assert constraint_rows(c.model, mode.name) == list(mode.rows), (text, mode.name)


def test_csv_header_units_and_switch_named_torques(launch, tmp_path):
    from testbed import __version__
    from testbed.report.writers import write_csv

    model, sol = launch
    comments, header, rows = _read(write_csv(model, sol, tmp_path / "l.csv"))
    assert header == ["t [s]", "mode", "cmd_B", "cmd_C", "theta [rad]", "psi [rad]", "q [rad]", "psi_dot [rad/s]",
                      "q_dot [rad/s]", "phi_S [rad]", "u [rad/s]", "tau_s_S [N*m]", "lambda_B [N*m]",
                      "lambda_C [N*m]", "E_kin [J]", "E_pot [J]"]
    meta = "\n".join(comments)
    assert f"testbed {__version__}" in meta
    assert "parameter set: calibrated" in meta and "sequence: BRK->SEA" in meta
    assert f"switch times [s]: {sol.switch_times[0]:.6g}" in meta
    assert "B engage 0.022 s release 0.022 s, C engage 0.023 s release 0.023 s" in meta
    col = {name.split(" [")[0]: i for i, name in enumerate(header)}
    in_brk = [r for r in rows if r[col["mode"]] == "BRK"]
    in_sea = [r for r in rows if r[col["mode"]] == "SEA"]
    assert in_brk and in_sea
    assert all(r[col["lambda_B"]] != "" and r[col["lambda_C"]] != "" for r in in_brk)  # BRK = B + C
    assert all(r[col["lambda_B"]] == "" and r[col["lambda_C"]] != "" for r in in_sea)  # SEA = C alone
    # the values are the mode's own constraint torques, row by switch
    r = in_sea[len(in_sea) // 2]
    x = [float(r[col[n]]) for n in model.state_names]
    lam = np.array(model.lam("SEA")(x, float(r[col["u"]]), sol.params)).ravel()
    assert float(r[col["lambda_C"]]) == pytest.approx(lam[0], rel=1e-6, abs=1e-9)
    r = in_brk[len(in_brk) // 2]
    x = [float(r[col[n]]) for n in model.state_names]
    lam = np.array(model.lam("BRK")(x, float(r[col["u"]]), sol.params)).ravel()
    assert [float(r[col["lambda_B"]]), float(r[col["lambda_C"]])] == pytest.approx(lam, rel=1e-6, abs=1e-9)


def test_pandas_reads_past_the_comments(launch, tmp_path):
    pd = pytest.importorskip("pandas")
    from testbed.report.writers import write_csv

    model, sol = launch
    df = pd.read_csv(write_csv(model, sol, tmp_path / "l.csv"), comment="#")
    assert len(df) == int(round(sol.tf * 1000)) + 1 and df["q_dot [rad/s]"].notna().all()
    assert df.loc[df["mode"] == "SEA", "lambda_B [N*m]"].isna().all()


def test_mat_has_units_and_header(launch, tmp_path):
    from scipy.io import loadmat

    from testbed.report.writers import write_mat

    model, sol = launch
    mat = loadmat(str(write_mat(model, sol, tmp_path / "l.mat")))
    units = mat["units"][0, 0]
    assert str(units["q_dot"][0]) == "rad/s" and str(units["lambda_C"][0]) == "N*m"
    lam_b = mat["lambda_B"].ravel()
    modes = mat["mode"].ravel()
    assert np.isnan(lam_b[modes == 2]).all() and np.isfinite(lam_b[modes == 1]).all()


def test_torque_source_columns_have_torque_units():
    from testbed.report.writers import column_units

    m = compiled("M-C-S-L\nM: Motor(source = torque)\nS: Spring(input = b)\nL: Link(a = rigid)").model
    assert m.control_names == ["tau_m"]
    units = column_units(m, ["theta_dot", "chi", "tau_m", "tau_s_S", "lambda_C"])
    assert units == {"theta_dot": "rad/s", "chi": "rad", "tau_m": "N*m", "tau_s_S": "N*m", "lambda_C": "N*m"}


def test_header_says_a_collapsed_phase_and_how_the_optimum_was_certified(launch, tmp_path):
    """Issue 9 item 4: a phase below 1 ms is named collapsed in the CSV comment header too."""
    import copy

    from testbed.report.writers import write_csv

    model, sol = launch
    comments, _, _ = _read(write_csv(model, sol, tmp_path / "a.csv"))
    assert any(c.startswith("certificate: confidence ") for c in comments)
    assert any(c.startswith("grid: ") and "discretization error" in c for c in comments)
    collapsed = copy.copy(sol)
    collapsed.durations = [2e-4, sol.tf - 2e-4]
    seq = next(c for c in _read(write_csv(model, collapsed, tmp_path / "b.csv"))[0] if c.startswith("sequence:"))
    assert seq == "sequence: BRK->SEA (BRK collapsed: same as SEA)"


def test_the_held_command_integrates_to_the_optimal_motor_angle(launch):
    """Each sample's u is the optimal command's mean over its period, so a controller holding it
    for 1 ms drives a velocity-source motor through the optimal theta at every sample (u
    sampled at t_k had held each edge up to a period late: the replayed launch missed its
    optimum by up to 0.27 %); the switch commands change on the sample nearest their time."""
    from testbed.report.writers import trajectory_table

    model, sol = launch
    cols = trajectory_table(model, sol)
    t, u, theta = cols["t"], cols["u"], cols["theta"]
    assert np.abs(u).max() <= model.p0()[model.param_index("M.u_max")] + 1e-12  # a mean of admissible values
    np.testing.assert_allclose(theta[0] + np.concatenate([[0.0], np.cumsum(u[:-1] * np.diff(t))]), theta,
                               atol=1e-9)
    release = sol.switch_times[0] - 0.022  # BRK -> SEA: the brake's release, commanded its delay early
    k = int(np.flatnonzero(np.diff(cols["cmd_B"]) != 0)[0]) + 1
    assert abs(t[k] - release) <= 0.5e-3 + 1e-12


def test_the_table_ends_at_t_f_when_the_durations_sum_just_below_it(launch):
    """Ipopt holds sum(T_p) = t_f within its tolerance: SEA at t_f = 0.5 s summed to 0.49999999964 s
    and the CSV ended at 0.499 s (501 rows), its last q_dot 4.2243 against the 4.2379 printed."""
    import copy

    from testbed.report.writers import trajectory_table

    model, sol = launch
    short = copy.copy(sol)
    short.durations = [d * (1 - 1.2e-9) for d in sol.durations]
    assert short.tf < 0.3
    table = trajectory_table(model, short)
    assert len(table["t"]) == 301 and table["t"][-1] == pytest.approx(0.3)
    assert table["q_dot"][-1] == pytest.approx(sol.final_velocity, rel=1e-6)


def test_a_command_before_t0_and_api_overrides_are_in_the_header(launch, tmp_path):
    """A first phase shorter than a switch's delay (DEC 17.7 ms before SEA, the clutch engaging
    23 ms after its command) had its edge silently held from t = 0; parameters overridden through
    the API (S.K = 25) were not in the file, whose header named only the set."""
    import copy

    from testbed.report.writers import early_commands, write_csv

    model, sol = launch
    import dataclasses

    dec = copy.copy(sol)
    dec.spec = dataclasses.replace(sol.spec, sequence=("DEC", "SEA"))
    dec.durations = [0.0177, sol.tf - 0.0177]
    delay = float(sol.params[model.param_index("C.delay_engage")])
    assert early_commands(model, dec) == [("C", True, pytest.approx(0.0177 - delay))]
    assert early_commands(model, sol) == []  # BRK->SEA: the brake's release is commanded after t = 0
    changed = copy.copy(sol)
    changed.params = sol.params.copy()
    changed.params[model.param_index("S.K")] = 25.0
    comments, _, _ = _read(write_csv(model, changed, tmp_path / "k.csv"))
    assert "parameters changed from the set: S.K = 25 N*m/rad" in comments
    comments, _, _ = _read(write_csv(model, dec, tmp_path / "d.csv"))
    assert any(c.startswith("WARNING: cmd_C must engage at -0.0053 s, before the run starts") for c in comments)


def test_the_mat_file_is_written_where_it_is_named(launch, tmp_path):
    """scipy had written `run.mat` for `run` (returning `run`) and `outdir.mat` for a folder."""
    from testbed.errors import OutputError
    from testbed.report.writers import write_mat

    model, sol = launch
    assert write_mat(model, sol, tmp_path / "run").is_file()
    with pytest.raises(OutputError, match="is a folder"):
        write_mat(model, sol, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_the_writers_make_missing_folders_and_refuse_a_bad_rate(launch, tmp_path):
    """From Python, write_csv/write_json into a missing folder were FileNotFoundErrors (the command
    line makes the folders), a folder a raw IsADirectoryError, rate=0 a ZeroDivisionError."""
    from testbed.errors import OutputError, RequestError
    from testbed.report.writers import write_csv, write_json

    model, sol = launch
    assert write_csv(model, sol, tmp_path / "new" / "a.csv").is_file()
    assert write_json(sol, tmp_path / "new2" / "a.json").is_file()
    with pytest.raises(OutputError, match="is a folder"):
        write_csv(model, sol, tmp_path)
    for rate in (0, -5, float("nan"), "1000"):
        with pytest.raises(RequestError, match="sampling rate must be a positive number"):
            write_csv(model, sol, tmp_path / "r.csv", rate=rate)
