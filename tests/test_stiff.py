"""Stiff chains (issue 9, item 5): the default grid sized by each phase's fastest mode.

`mode_frequency` against hand-derived natural frequencies at seeded random
parameters; the grid rule's invariants (the BSA's grid unchanged, every
phase of a stiff problem resolved); and the certified solve of
configs/two_springs.tb verified by simulation.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from conftest import CONFIGS
from testbed import compile_file, compile_text
from testbed.optimal.launch import (LEADING_SPAN, POINTS_PER_PERIOD, STIFF_IPOPT, make_spec,
                                    solve_launch)
from testbed.optimal.globalize import prefix_spec, suffix_spec
from testbed.optimal.problem import launch_phase, mode_frequency


def _inertia(model, name):
    return next(float(b.inertia) for b in model.bodies if b.name == name)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sea_frequency_is_sqrt_k_over_j(seed):
    rng = np.random.default_rng(seed)
    K, J = rng.uniform(2, 80), rng.uniform(0.005, 0.2)
    # velocity-source motor: the spring ties the link to a commanded angle; no gravity, no damping
    model = compile_text(f"M-S-L\nS: Spring(K = {K} N*m/rad, d = 0 N*m*s/rad)\n"
                         f"L: Link(a = rigid, L = {J} kg*m^2, L_m = 0 kg, d = 0 N*m*s/rad)")
    w = math.sqrt(K / _inertia(model, "l"))
    assert mode_frequency(model, "SEA") == pytest.approx(w, rel=1e-9)
    assert mode_frequency(model, "SEA", from_rest=True) == pytest.approx(w, rel=1e-9)
    # friction does not hide the oscillation (it is linearized as sliding, not by tanh's slope at rest)
    assert "model.eps" in model.param_names


@pytest.mark.parametrize("seed", [0, 1])
def test_two_springs_shaft_mode_counts_only_where_the_motor_can_reach_it(seed):
    rng = np.random.default_rng(seed)
    K2 = rng.uniform(10, 60)
    model = compile_text(f"M-S-B-C-S-L\nS2: Spring(input = b, K = {K2} N*m/rad, d = 0 N*m*s/rad)\n"
                         "L: Link(a = rigid, L_m = 0 kg, d = 0 N*m*s/rad)", params="calibrated")
    J_r, J_l = _inertia(model, "r"), _inertia(model, "l")
    w_shaft = math.sqrt(K2 * (1 / J_r + 1 / J_l))  # the free shaft r against the link through S2
    # B: the brake holds s, the clutch is open: r-S2-l oscillates, but no motor command reaches it
    assert mode_frequency(model, "B") == pytest.approx(w_shaft, rel=1e-9)
    assert mode_frequency(model, "B", from_rest=True) == 0.0
    # B_C: r is held with s; the link swings on S2 alone, still out of the motor's reach
    assert mode_frequency(model, "B_C") == pytest.approx(math.sqrt(K2 / J_l), rel=1e-9)
    assert mode_frequency(model, "B_C", from_rest=True) == 0.0


def _sequences(model, n):
    """Every sequence of up to `n` phases with no mode twice in a row (a repeat is refused)."""
    return [s for k in range(1, n + 1) for s in itertools.product(model.mode_names, repeat=k)
            if all(a != b for a, b in zip(s, s[1:]))]


def _moved(plain, launch):
    """The model-less grid with its launch grid (last) moved to phase `launch`."""
    cols = list(plain)
    cols[launch], cols[-1] = cols[-1], cols[launch]
    return tuple(cols)


def test_the_bsa_default_grid_does_not_move():
    """The stiffness check leaves the BSA's grids as they are: the only difference the model
    makes is where the launch grid goes (the last phase that drives the link)."""
    moved = 0
    for params in ("paper", "calibrated"):
        bsa = compile_file(CONFIGS / "bsa.tb", params=params)
        for seq in _sequences(bsa, 3):
            launch = launch_phase(bsa, seq)
            moved += launch != len(seq) - 1
            for tf in (0.2, 0.5, 1.0, 2.0):
                spec, plain = make_spec(seq, tf=tf, model=bsa), make_spec(seq, tf=tf)
                assert spec.collocation == _moved(plain.collocation, launch) and dict(spec.ipopt) == {}, \
                    (params, seq, tf)
            assert make_spec(seq, tf_max=0.5, q0=0.5, model=bsa).collocation == \
                _moved(make_spec(seq, tf_max=0.5).collocation, launch)
    assert moved > 0  # SEA->DEC, SEA->STG, BRK->SEA->DEC, ...
    assert [c.intervals for c in make_spec(("SEA", "DEC"), tf=1.0, model=bsa).collocation] == [40, 10]


def test_a_sub_sequence_is_solved_on_its_own_grid():
    """The suffix and the prefix an `optimize` solves get the grid their own solve gets, whether
    the sequence's grid was made with the model or without it."""
    bsa = compile_file(CONFIGS / "bsa.tb", params="calibrated")
    for seq in (s for s in _sequences(bsa, 3) if len(s) > 1):
        for model in (bsa, None):
            spec = make_spec(seq, tf=1.0, model=model)
            for sub, cut in ((suffix_spec(spec, bsa), seq[1:]), (prefix_spec(spec, bsa), seq[:-1])):
                own = make_spec(cut, tf=1.0, model=bsa).collocation
                # the model-less grid of a sequence ending in a coasting mode has its launch
                # grid last, and so does its suffix
                if model is None and launch_phase(bsa, seq) != len(seq) - 1 and cut == seq[1:]:
                    own = make_spec(cut, tf=1.0).collocation
                assert sub.collocation == own, (seq, model is None, sub.sequence)


def test_every_phase_of_two_springs_gets_its_points_per_period():
    model = compile_file(CONFIGS / "two_springs.tb", params="calibrated")
    stiff = 0
    for seq in _sequences(model, 2):
        for tf in (0.4, 1.0, 2.0):
            spec = make_spec(seq, tf=tf, model=model)
            for ph, (mode, col) in enumerate(zip(seq, spec.collocation)):
                span = tf if ph == launch_phase(model, seq) else min(tf, LEADING_SPAN)
                periods = mode_frequency(model, mode, from_rest=ph == 0) * span / (2 * math.pi)
                # resolved, or at the interval cap
                assert col.degree * col.intervals >= POINTS_PER_PERIOD * periods or col.intervals >= 160
            if spec.ipopt:
                stiff += 1
                assert dict(spec.ipopt) == STIFF_IPOPT
    assert stiff > 0
    # the launch problem of issue 9: SEA's 74 rad/s (K2 = 30 N*m/rad on the light input shaft)
    spec = make_spec(("B", "SEA"), tf=1.0, model=model)
    assert [c.degree for c in spec.collocation] == [3, 5]


@pytest.fixture(scope="module")
def two_springs():
    model = compile_file(CONFIGS / "two_springs.tb", params="calibrated")
    return model, solve_launch(model, make_spec(("B", "SEA"), tf=1.0, model=model))


@pytest.mark.slow
def test_two_springs_certified_solve_agrees_with_the_simulation(two_springs):
    model, sol = two_springs
    sim = sol.info["simulation"]
    assert sol.success
    assert sim["mismatch"] < 0.01
    assert abs(sim["v_simulation"] - sol.objective) < 0.01 * sol.objective
    assert sol.info["discretization"]["simulation_mismatch"] == sim["mismatch"]


@pytest.mark.slow
def test_two_springs_is_not_below_the_plain_degree_3_grid(two_springs):
    # measured: 4.80 rad/s (B 0.16-0.19 s) against 4.48 (B 0.41 s) on the plain grid, both simulated;
    # since its L-BFGS starts the plain grid finds 4.8124 with B 0.19 s, but its 10 points per
    # period overstate it: the command reaches 4.7898 in the simulation.  What a launch achieves
    # is its simulated value, so that is what the certified solve must not fall below.
    from testbed.optimal.globalize import optimize
    from testbed.optimal.simulate import verify

    model, sol = two_springs
    plain = optimize(model, make_spec(("B", "SEA"), tf=1.0), refine=False)
    assert sol.info["simulation"]["v_simulation"] >= verify(model, plain)["v_simulation"] * (1 - 1e-3)
    assert sol.objective >= verify(model, plain)["v_simulation"] * (1 - 1e-3)


@pytest.mark.slow
@pytest.mark.ci
def test_two_springs_certification_converges(two_springs):
    _, sol = two_springs
    assert sol.info["discretization"]["converged"], sol.info["discretization"]["rounds"]


@pytest.mark.slow
@pytest.mark.ci
def test_two_springs_is_globalized_on_degree_3_and_certified_on_degree_5(two_springs):
    from testbed.report.writers import summary

    model, sol = two_springs
    scr = sol.info["screening"]
    assert [d for d, _ in scr["grid"]] == [3, 3]  # the starts ran on the screening grid
    assert [c.degree for c in sol.spec.collocation] == [3, 5]  # the answer is the stiff grid's
    assert scr["runs"][-1]["status"] == "Solve_Succeeded"
    assert summary(sol)["screening"] == scr
    # the stiff grid resolves the 74 rad/s mode: its simulation agrees within 0.1 %
    assert sol.info["simulation"]["mismatch"] < 1e-3


@pytest.mark.slow
def test_a_sweep_of_a_stiff_problem_screens_every_point_like_a_solve():
    # the sweep's points kept the base spec's grid but not its Ipopt options, so a stiff sweep
    # stopped with "spec differs from the built OCP"; now each point is screened and lifted
    from testbed.studies.sweep import sweep

    model = compile_file(CONFIGS / "two_springs.tb", params="calibrated")
    res = sweep(model, ("SEA",), "tf", [0.9, 1.0])
    for sol in res.solutions:
        assert sol.success and [c.degree for c in sol.spec.collocation] == [5]
        assert [d for d, _ in sol.info["screening"]["grid"]] == [3]
    assert res.objectives[1] >= res.objectives[0] * (1 - 1e-3)


@pytest.mark.slow
def test_a_stiff_sequence_is_not_below_its_suffix_after_the_lift():
    # DEC->SEA on two_springs: its screening optimum embeds SEA's, but lifted onto the stiff grid
    # (DEC: the free shaft at 169 rad/s) it came out at 4.2586 rad/s, below SEA's 4.2757
    from testbed.optimal.globalize import optimize

    model = compile_file(CONFIGS / "two_springs.tb", params="calibrated")
    spec = make_spec(("DEC", "SEA"), tf=1.0, model=model)
    assert spec.screen_degree is not None
    sol = optimize(model, spec)
    sea = optimize(model, make_spec(("SEA",), tf=1.0, model=model))
    assert sol.info["baseline"]["objective"] == pytest.approx(sea.objective, rel=1e-9)  # the same suffix solve
    assert sol.objective >= sea.objective * (1 - 1e-6)


@pytest.mark.slow
def test_the_lift_converges_where_the_free_shaft_rings_fastest():
    # SEA->DEC: the clutch opens onto S2's free input shaft (169 rad/s); the small-barrier warm
    # re-solve and the adaptive barrier both ran out of iterations lifting it onto degree 5
    from testbed.optimal.globalize import optimize
    from testbed.optimal.simulate import verify

    model = compile_file(CONFIGS / "two_springs.tb", params="calibrated")
    spec = make_spec(("SEA", "DEC"), tf=1.0, model=model)
    assert spec.collocation[-1].degree == 5
    sol = optimize(model, spec)
    assert sol.success and sol.info["screening"]["runs"][-1]["status"] == "Solve_Succeeded"
    assert verify(model, sol)["mismatch"] < 1e-2


@pytest.mark.slow
def test_a_stiff_sequence_is_not_below_the_prefix_a_search_hands_in():
    # SEA->B_C on two_springs: the screened optimum embeds SEA's screening twin, but lifted onto
    # the stiff grid it came out at 4.2697 rad/s, 0.14 % below SEA's 4.2757; the search's SEA
    # (solved on its own stiff grid) is now lifted in its place where the lift lands lower
    from testbed.optimal.globalize import optimize

    model = compile_file(CONFIGS / "two_springs.tb", params="calibrated")
    sea = optimize(model, make_spec(("SEA",), tf=1.0, model=model))
    spec = make_spec(("SEA", "B_C"), tf=1.0, model=model)
    assert spec.screen_degree is not None
    sol = optimize(model, spec, prefix=sea)
    assert sol.objective >= sea.objective * (1 - 1e-6), (sol.objective, sea.objective)
