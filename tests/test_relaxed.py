"""The relaxed (convexified) sequence search: its bounds come from the problem data,
and the fast path (relax, round) runs in CI."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIGS, compiled
from testbed.optimal.problem import problem_data
from testbed.sequences.relaxed import relaxed_problem, relaxed_sequence


def _phi_rows(rp):
    """Bounds of the spring rows: every g row after the dynamics and weight rows."""
    model, N = rp.data.model, rp.intervals
    skip = model.nx * (N + 1) + N
    return rp.ubg[skip:]


def test_params_override_of_phi_max_reaches_the_relaxed_bound():
    model = compiled("M-S-B-C-L").model
    K = float(model.p0()[model.param_index("S.K")])
    tau_max = float(model.p0()[model.param_index("S.tau_max")])
    for phi_max in (0.05, 0.11):
        data = problem_data(model, {"S.phi_max": phi_max})
        rp = relaxed_problem(model, data, tf=0.5, intervals=4)
        rows = _phi_rows(rp)
        # one row per node per spring (tau_s = K phi: the phi row carries both limits)
        assert len(rows) == 4
        assert rows == pytest.approx(min(phi_max, tau_max / K))


def test_relaxed_bounds_hold_theta_dot_of_a_torque_motor_and_find_theta_by_name():
    from testbed import compile_file

    model = compile_file(CONFIGS / "clutched_sea.tb")
    data = problem_data(model, {"M.u_max": 1.25})
    rp = relaxed_problem(model, data, tf=0.5, intervals=4)
    nx, N = model.nx, 4
    ub_X = rp.ubw[: nx * (N + 1)].reshape((nx, N + 1), order="F")
    i_td = model.state_names.index("theta_dot")
    i_th = model.state_names.index("theta")
    assert ub_X[i_td] == pytest.approx(1.25)
    assert ub_X[i_th] == pytest.approx(data.limit("theta"))
    free = [i for i in range(nx) if i not in (i_td, i_th)]
    assert np.all(np.isinf(ub_X[free]))


@pytest.mark.slow
@pytest.mark.ci
def test_relaxed_rounding_is_a_launching_sequence_with_weights_on_the_simplex():
    model = compiled("M-S-B-C-L", params="calibrated").model
    res = relaxed_sequence(model, tf=0.5, intervals=12, rho=(0.0, 1.0), max_phases=2, resolve=False)
    assert res.weights.shape == (12, len(model.mode_names))
    assert np.allclose(res.weights.sum(axis=1), 1.0, atol=1e-6)
    assert np.all(res.weights >= -1e-8)
    assert not model.mode(res.sequence[-1]).link_held
    assert sum(res.durations) == pytest.approx(0.5)
    assert res.relaxed_objective > 0


def test_fastest_spring_reflects_a_torque_motor_rotor_through_its_gear():
    """sqrt(K / J_m) with J_m = M gear^2 + S_i at the given parameters (not the bare M + S_i)."""
    from testbed import compile_text
    from testbed.sequences.relaxed import _fastest_spring

    model = compile_text("M-S-L\nM: Motor(source = torque)\nL: Link(a = rigid)\n")
    assert [(s.input_body, s.output_body) for s in model.springs] == [("m", "l")]
    rng = np.random.default_rng(7)
    for gear in (108.0, *rng.uniform(20.0, 150.0, 2)):
        p = model.p0(**{"M.gear": gear})
        v = dict(zip(model.param_names, p))
        J_m = v["M.M"] * gear ** 2 + v["S.S_i"]
        J_l = v["S.S_o"] + v["S.T_i"] + v["S.T_o"] + v["L.L"]
        assert _fastest_spring(model, p) == pytest.approx(np.sqrt(v["S.K"] / min(J_m, J_l)), rel=1e-12)
    # the velocity-source motor imposes theta: only the link end counts
    vel = compile_text("M-S-L\nL: Link(a = rigid)\n")
    v = dict(zip(vel.param_names, vel.p0()))
    J_l = v["S.S_o"] + v["S.T_i"] + v["S.T_o"] + v["L.L"]
    assert _fastest_spring(vel, vel.p0()) == pytest.approx(np.sqrt(v["S.K"] / J_l), rel=1e-12)


def test_the_relaxed_solve_prints_no_ipopt_banner():
    """Ipopt's banner went to stdout before `search --method relaxed --json`'s JSON (the only
    Ipopt instance without ``sb``): a process of its own, where it would be the first."""
    import os
    import subprocess
    import sys

    code = ("import testbed; from testbed.sequences.relaxed import relaxed_sequence; "
            "m = testbed.compile_text('M-S-B-C-L', params='calibrated'); "
            "relaxed_sequence(m, tf=0.3, intervals=4, rho=(0.0,), max_phases=1, resolve=False)")
    env = {k: v for k, v in os.environ.items() if k != "TESTBED_DEBUG"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "Ipopt" not in out.stdout and out.stdout.strip() == "", out.stdout
