"""Forward simulation: the compiled model against the hand-built reference,
collocation against simulation (< 1 %), replays, and the exported trajectory."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import reference_models as ref
from conftest import CONFIGS
from testbed.optimal.launch import make_spec
from testbed.optimal.globalize import optimize
from testbed.optimal.ocp import initial_state
from testbed.optimal.simulate import delayed_segments, replay, rollout, simulate, verify


@pytest.fixture(scope="module")
def models():
    from testbed import compile_file

    return {(k, ps): compile_file(CONFIGS / f"{k}.tb", params=ps)
            for k in ("bsa", "sea") for ps in ("paper", "calibrated")}


@pytest.fixture(scope="module")
def solutions(models):
    m = models[("bsa", "calibrated")]
    sea = optimize(m, make_spec(("SEA",), tf=1.0), n_starts=4)
    bsa = optimize(m, make_spec(("BRK", "SEA"), tf=1.0), baseline=sea, n_starts=4)
    msl = optimize(models[("sea", "calibrated")], make_spec(("SEA",), tf=1.0), n_starts=4)
    stg = optimize(m, make_spec(("STG", "SEA"), tf_max=0.5, q0=math.radians(30)), n_starts=4)
    return {"BRK,SEA": bsa, "SEA": sea, "M-S-L": msl, "STG,SEA": stg}


@pytest.mark.parametrize("kind", ["bsa", "sea"])
@pytest.mark.parametrize("params", ["paper", "calibrated"])
def test_compiled_model_matches_reference(models, kind, params):
    """f, g, λ, φ, τ_s and E_pot of the compiler equal the hand derivation at
    seeded random points (E_kin differs in the motor term, not used here)."""
    m = models[(kind, params)]
    r = getattr(ref, kind)(params)
    assert m.state_names == r.state_names and m.mode_names == r.mode_names
    pm, pr = m.p0(), r.p0()
    rng = np.random.default_rng(7)
    for mode in r.mode_names:
        for _ in range(5):
            x, u = rng.normal(size=r.nx), rng.normal()
            np.testing.assert_allclose(np.array(m.f(mode)(x, u, pm)).ravel(), np.array(r.f(mode)(x, u, pr)).ravel(), rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(np.array(m.g(mode)(x, pm)).ravel(), np.array(r.g(mode)(x, pr)).ravel(), rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(np.array(m.lam(mode)(x, u, pm)).ravel(), np.array(r.lam(mode)(x, u, pr)).ravel(), rtol=1e-9, atol=1e-9)
            om = [np.array(v).ravel() for v in m.functions["outputs"](x, u, pm)]
            orf = np.array(r.functions["outputs"](x, u, pr)).ravel()
            np.testing.assert_allclose(np.concatenate([om[0], om[1], om[3]]), orf[[0, 1, 3]], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("case", ["BRK,SEA", "SEA", "M-S-L", "STG,SEA"])
def test_collocation_matches_simulation(models, solutions, case):
    sol = solutions[case]
    model = models[("sea", "calibrated")] if case == "M-S-L" else models[("bsa", "calibrated")]
    check = verify(model, sol)
    assert check["mismatch"] < 0.01, check


def test_local_errors_are_each_phases_own(models, solutions):
    """`verify`'s per-phase local error simulates each phase from its collocated start: in the
    first phase (and a single-phase solution) it is the whole run's error; in a later phase the
    whole run also carries the earlier phases' error, the local run does not."""
    m = models[("bsa", "calibrated")]
    sea = verify(m, solutions["SEA"])
    assert sea["phase_local_error"] == pytest.approx(sea["phase_state_error"], rel=1e-12, abs=1e-15)
    sol = solutions["BRK,SEA"]
    check = verify(m, sol)
    assert check["phase_local_error"][0] == pytest.approx(check["phase_state_error"][0], rel=1e-12, abs=1e-15)
    # BRK holds the link: the whole run leaves BRK where the collocation does (1e-13), so the SEA
    # phase's own error is the whole run's there, not simulated again; simulated again (as
    # where an earlier phase has an error), it agrees
    from testbed.optimal.problem import spec_data
    from testbed.optimal.simulate import SAME_START, _local_errors

    assert check["phase_state_error"][0] <= SAME_START
    assert check["phase_local_error"][1] == check["phase_state_error"][1]
    forced = _local_errors(m, sol, spec_data(m, sol.spec, sol.params), 1000.0,
                           [1.0] + check["phase_state_error"][1:])
    assert forced[1] == pytest.approx(check["phase_local_error"][1], rel=1e-6)
    # STG->SEA: the STG phase's error is carried into SEA by the whole run, not by the local run
    stg = verify(m, solutions["STG,SEA"])
    assert stg["phase_state_error"][0] > SAME_START
    local, whole = stg["phase_local_error"][1], stg["phase_state_error"][1]
    assert 0 <= local and np.isfinite(local) and local != whole


def test_rollout_agrees_with_cvodes(models):
    m = models[("bsa", "calibrated")]
    p, x0 = m.p0(), initial_state(m)
    ph = rollout(m, p, x0, [("BRK", 0.2, lambda t, x: 1.5), ("SEA", 0.3, lambda t, x: -1.5)], dt=1e-3)
    from testbed.optimal.simulate import Segment

    segs = [Segment("BRK", 0.0, 0.2, np.array([1.5])), Segment("SEA", 0.2, 0.3, np.array([-1.5]))]
    sim = simulate(m, p, x0, segs)
    np.testing.assert_allclose(ph[-1].x[-1], sim.x_final, atol=2e-3)


def test_reset_map_applied_at_switch(models):
    """Entering SEA from DEC with ψ̇ ≠ q̇: the plastic impact conserves momentum."""
    m = models[("bsa", "calibrated")]
    p = m.p0()
    x = np.array([0.0, 0.0, 0.0, 2.0, 0.0])
    segs = [Segment_(m, "DEC", 0.0, 1e-9), Segment_(m, "SEA", 1e-9, 1e-9)]
    sim = simulate(m, p, x, segs)
    Js = sum(p[m.param_index(n)] for n in ("S.S_o", "S.T_i", "S.T_o", "B.B", "C.C_i"))
    Jl = p[m.param_index("L.L")]
    v = sim.x_final[3]
    assert sim.x_final[3] == pytest.approx(sim.x_final[4], abs=1e-9)
    assert (Js + Jl) * v == pytest.approx(Js * 2.0, rel=1e-5)


def Segment_(m, mode, t0, h):
    from testbed.optimal.simulate import Segment

    return Segment(mode, t0, h, np.array([0.0]))


def test_delayed_switches_engage_late(models, solutions):
    m = models[("bsa", "calibrated")]
    sol = solutions["BRK,SEA"]
    segs = delayed_segments(m, sol, sol.params)
    t_switch = sol.switch_times[0]
    first_sea = next(s.t0 for s in segs if s.mode == "SEA")
    assert first_sea == pytest.approx(t_switch + 0.022, abs=1e-9)
    assert sum(s.h for s in segs) == pytest.approx(sol.tf)


def test_replay_reports_losses(solutions):
    from testbed import compile_file

    m = compile_file(CONFIGS / "bsa.tb", params="calibrated")
    mh = compile_file(CONFIGS / "bsa.tb", params="calibrated", hysteresis=True)
    out = replay(m, solutions["STG,SEA"], hysteresis_model=mh)
    for key in ("nominal", "hysteresis", "hysteresis_loss", "delayed", "delay_loss"):
        assert math.isfinite(out[key]), out
    assert out["nominal"] == pytest.approx(solutions["STG,SEA"].objective, rel=0.01)
    assert abs(out["delay_loss"]) > 1e-4  # 22/23 ms late matters for a timed release


def test_exports(models, solutions, tmp_path):
    from scipy.io import loadmat

    from testbed.report.plots import plot_solution
    from testbed.report.writers import summary, trajectory_table, write_csv, write_json, write_mat

    m = models[("bsa", "calibrated")]
    sol = solutions["BRK,SEA"]
    sol.info["simulation"] = verify(m, sol)
    cols = trajectory_table(m, sol)
    n = len(cols["t"])
    assert n == int(round(sol.tf * 1000)) + 1
    for c in ("mode", "cmd_B", "cmd_C", "theta", "psi", "q", "psi_dot", "q_dot", "phi_S", "tau_s_S",
              "lambda_B", "lambda_C", "E_kin", "E_pot", m.control_names[0]):
        assert c in cols
    # the brake release is commanded B.delay = 22 ms before the optimal switch
    if sol.durations[0] > 0.03:
        t_cmd = cols["t"][np.argmax(np.array(cols["cmd_B"]) == 0)]
        assert t_cmd == pytest.approx(sol.switch_times[0] - 0.022, abs=1.5e-3)
    write_csv(m, sol, tmp_path / "a.csv")
    mat = loadmat(str(write_mat(m, sol, tmp_path / "a.mat")))
    assert mat["q_dot"].shape == (n, 1)
    data = json.loads(write_json(sol, tmp_path / "a.json").read_text())
    assert data["simulation_mismatch"] < 0.01 and data["status"] == sol.status
    assert summary(sol)["phase_durations"] == pytest.approx(sol.durations)
    assert plot_solution(m, sol, tmp_path / "a.png").stat().st_size > 10_000


def test_compiled_hysteresis_matches_reference():
    """The Bouc-Wen variant: h state last, tau_s = K (phi - h), same ḣ law."""
    from testbed import compile_file

    m = compile_file(CONFIGS / "bsa.tb", params="calibrated", hysteresis=True)
    r = ref.bsa("calibrated", hysteresis=True)
    assert m.state_names[-1].startswith("h") and m.nx == r.nx
    pm, pr = m.p0(), r.p0()
    rng = np.random.default_rng(3)
    for mode in r.mode_names:
        x, u = rng.normal(size=r.nx) * 0.3, rng.normal()
        np.testing.assert_allclose(np.array(m.f(mode)(x, u, pm)).ravel(), np.array(r.f(mode)(x, u, pr)).ravel(), rtol=1e-9, atol=1e-9)


def test_replay_says_when_late_switches_break_a_path_bound(models):
    """BRK->SEA at t_f = 0.5 s replayed with uncompensated delays reached 5.8895 rad/s against its
    5.712 optimum, a 'loss' of -0.178 rad/s: the late clutch charged the spring to |phi| 0.33 > 0.3.
    The replay says how far the delayed run breaks the bound (an independent check here)."""
    from testbed.optimal.problem import spec_data
    from testbed.optimal.simulate import path_excess, simulate

    m = models[("bsa", "calibrated")]
    sol = optimize(m, make_spec(("BRK", "SEA"), tf=0.5), n_starts=4)
    out = replay(m, sol)
    sim = simulate(m, sol.params, np.zeros(m.nx), delayed_segments(m, sol, sol.params), rate=1000.0)
    phi = np.array([float(m.functions["outputs"](x, 0.0, sol.params)[0]) for x in sim.x])
    bound = spec_data(m, sol.spec, sol.params).springs[0].phi_raw
    assert out["delayed_path_violation"] == pytest.approx(np.abs(phi).max() / bound - 1, rel=1e-6)
    if out["delay_loss"] < 0:  # faster with late switches only by breaking the bound
        # the spring's deflection bound or its torque bound (K phi_max = tau_max here: one bound)
        assert out["delayed_path_violation"] > 1e-3 and ("phi" in out["delayed_path_worst"]
                                                       or "tau_s" in out["delayed_path_worst"])
    assert path_excess(spec_data(m, sol.spec, sol.params), sim.x)[0] == out["delayed_path_violation"]


def test_the_state_error_is_not_the_impact_at_a_switch(solutions, models):
    """STG->SEA from 30 deg reported max_state_error 1.918 (the clutch's jump in psi_dot: the
    simulation's sample at the switch is before the impact, the collocation's after it) where
    the trajectories agree to about 2e-3.  Compared off the switch instants, by hand here."""
    from testbed.optimal.simulate import segments_of, simulate, verify

    m = models[("bsa", "calibrated")]
    sol = solutions["STG,SEA"]
    check = verify(m, sol)
    sim = simulate(m, sol.params, np.array(sol.phases[0].x[0]), segments_of(sol), rate=1000.0)
    X, _, P = sol.sample(sim.t)
    off_switch = np.abs(sim.t[:, None] - np.array(sol.switch_times)[None, :]).min(axis=1) > 1e-9
    by_hand = np.abs(X - sim.x)[off_switch].max()
    assert check["max_state_error"] == pytest.approx(by_hand, rel=1e-6)
    assert check["max_state_error"] < 0.05


def test_the_replay_starts_where_the_spec_does(models):
    """`solve_launch(m, OcpSpec(..., x0=...), replay=True)` replayed from q0 (nominal 2.7187 rad/s
    against the solution's 1.2980): a perturbed replay of another problem."""
    from testbed.optimal.problem import OcpSpec

    m = models[("bsa", "calibrated")]
    sol = optimize(m, OcpSpec(("SEA",), tf=0.3, x0=(0.3, 0.0, 0.3, 0.0, 0.0)), n_starts=2)
    out = replay(m, sol)
    assert out["nominal"] == pytest.approx(sol.objective, rel=1e-3)
