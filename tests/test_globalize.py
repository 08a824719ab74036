"""Globalization: refusal before Ipopt, embeddings, the certificate, the regression cases of issue 9."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIGS, ROOT, compiled
from testbed.errors import RequestError
from testbed.optimal.globalize import certify, embed, optimize, prepend_rest
from testbed.optimal.launch import make_spec, solve_launch
from testbed.optimal.problem import PhaseTrajectory
from testbed.optimal.transcription import Ocp


def test_a_sequence_that_cannot_launch_is_refused_before_ipopt(monkeypatch):
    model = compiled("M-S-B-C-L").model

    def no_ipopt(*a, **k):
        raise AssertionError("Ipopt ran for a sequence that cannot launch")

    monkeypatch.setattr(Ocp, "solve", no_ipopt)
    with pytest.raises(RequestError, match="held in the last mode BRK"):
        optimize(model, make_spec(("SEA", "BRK"), tf=1.0))
    with pytest.raises(RequestError, match="no mode couples the motor"):
        optimize(model, make_spec(("DEC",), tf=1.0))


def test_cli_solve_refuses_sea_brk_with_exit_2_and_the_search_reason():
    from testbed.sequences.search import prune_reason

    model = compiled("M-S-B-C-L").model
    reason = prune_reason(model, ("SEA", "BRK"))
    out = subprocess.run([sys.executable, "-m", "testbed", "solve", str(CONFIGS / "bsa.tb"),
                          "--sequence", "SEA,BRK"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2
    assert reason in out.stderr
    assert "Solve_Succeeded" not in out.stdout


def _phase(mode, T, n, nx, rng):
    t = np.linspace(0, T, n)
    return PhaseTrajectory(mode, T, t, rng.normal(size=(n, nx)), t[:-1], rng.normal(size=(n - 1, 1)))


def test_prepend_rest_and_embed_keep_the_trajectory():
    rng = np.random.default_rng(3)
    ph = [_phase("SEA", 0.4, 6, 5, rng)]
    longer = prepend_rest(ph, 0.1)
    assert longer[0].duration == pytest.approx(0.5)
    # the end state and the late command are the same, shifted by the rest
    assert np.allclose(longer[0].x_at(np.array([0.5])), ph[0].x_at(np.array([0.4])))
    assert np.allclose(longer[0].x_at(np.array([0.05])), ph[0].x[0])
    assert np.allclose(longer[0].u_at(np.array([0.1 + 0.2])), ph[0].u_at(np.array([0.2])))
    emb = embed(ph, ("BRK", "STG", "SEA"))
    assert [p.mode for p in emb] == ["BRK", "STG", "SEA"]
    assert [p.duration for p in emb[:2]] == [0.0, 0.0]
    assert embed(ph, ("SEA", "BRK")) is None


def test_certificate_counts_agreeing_starts_and_the_next_basin():
    best = type("S", (), {"objective": 4.0})()
    ok = "Solve_Succeeded"
    rec = [{"start": "a", "status": ok, "objective": 4.0}, {"start": "b", "status": ok, "objective": 3.0},
           {"start": "c", "status": "Infeasible_Problem_Detected", "objective": 9.0},
           {"start": "embedding", "status": ok, "objective": 3.9999}]
    c = certify(best, rec)
    assert (c["starts"], c["converged"], c["agree"]) == (4, 3, 2)
    assert c["second_basin"] == 3.0 and c["confidence"] == "medium"
    assert c["embeddings"] == ["embedding"]
    assert certify(best, rec[:2])["confidence"] == "low"


@pytest.fixture(scope="module")
def bsa_cal():
    from testbed import compile_file

    return compile_file(CONFIGS / "bsa.tb", params="calibrated")


@pytest.mark.slow
@pytest.mark.ci
def test_brk_sea_at_tf_07_reaches_its_tf_06_value(bsa_cal):
    """Issue 9: a plain solve at t_f = 0.7 gave 5.386, below its own t_f = 0.6 result."""
    s7 = solve_launch(bsa_cal, make_spec(("BRK", "SEA"), tf=0.7), check=False)
    # on the same grid, the t_f = 0.6 optimum with 0.1 s of rest is feasible at 0.7
    s6 = solve_launch(bsa_cal, make_spec(("BRK", "SEA"), tf=0.6, horizon=0.7), check=False)
    assert s7.objective >= s6.objective * (1 - 1e-3)
    # on their own default grids (24 vs 28 intervals) the difference is discretization
    # error (issue 9 item 2, mesh refinement, not done yet): within 0.2 %
    s6_own = solve_launch(bsa_cal, make_spec(("BRK", "SEA"), tf=0.6), check=False)
    assert s7.objective >= s6_own.objective * (1 - 2e-3)
    sea = solve_launch(bsa_cal, make_spec(("SEA",), tf=0.7), check=False)
    assert s7.objective >= sea.objective - 1e-6  # never below its suffix
    cert = s7.info["certificate"]
    assert cert["starts"] == len(s7.info["starts"]) and cert["confidence"] in ("high", "medium", "low")
    assert "embedding" in cert["embeddings"]



def test_the_refinement_backs_off_only_where_refining_has_not_cured_an_excess():
    """A path excess on one nearly converged grid is refined first (the next grid may hold the
    bound: BRK->SEA at 0.9 s exceeded |phi| by 0.14 % on 72 intervals, 0.06 % on 144); two
    grids in a row, or the cap next, and the bounds are tightened."""
    from testbed.optimal.problem import Collocation, OcpSpec
    from testbed.optimal.refine import _backs_off

    spec = OcpSpec(("BRK", "SEA"), tf=0.9, collocation=(Collocation("radau", 3, 10), Collocation("radau", 3, 144)))
    capped = OcpSpec(("BRK", "SEA"), tf=0.9, collocation=(Collocation("radau", 3, 10), Collocation("radau", 3, 320)))
    once = [{"path_violation": 8e-4}, {"path_violation": 1.4e-3}]
    twice = [{"path_violation": 1.5e-3}, {"path_violation": 1.6e-3}, {"basin_switch": 5.9}, {"path_violation": 1.2e-3}]
    assert not _backs_off(once, spec, [1.7e-4], 5e-4, 1e-3, 320)
    assert _backs_off(once, capped, [1.7e-4], 5e-4, 1e-3, 320)  # no later grid to cure it
    assert not _backs_off(twice[:2], spec, [1.3e-4], 5e-4, 1e-3, 320)
    assert _backs_off(twice, spec, [1.3e-4, 1.4e-5], 5e-4, 1e-3, 320)
    assert not _backs_off(twice, spec, [1.3e-4, 3e-3], 5e-4, 1e-3, 320)  # the objective still moves
    assert not _backs_off(twice + [{"path_violation": 5e-4}], spec, [1e-5] * 3, 5e-4, 1e-3, 320)


@pytest.mark.slow
@pytest.mark.ci
def test_a_back_off_costs_nothing_where_refining_alone_holds_the_bounds(bsa_cal, monkeypatch):
    """Backed off on 72 intervals, BRK->SEA at t_f = 0.9 s ended at 5.8804 rad/s, below its own
    t_f = 0.8 s point (5.8872) and 0.1 % below the same refinement without a back-off, which
    holds the path bounds by itself on 144 intervals (the reference: never backs off)."""
    from testbed.optimal import refine as stage

    coarse = optimize(bsa_cal, make_spec(("BRK", "SEA"), tf=0.9, model=bsa_cal))
    certified = stage.refine(bsa_cal, coarse)
    monkeypatch.setattr(stage, "_backs_off", lambda *args: False)
    free = stage.refine(bsa_cal, coarse)
    assert free.info["discretization"]["path_violation"] < 1e-3  # ... and holds the bounds anyway
    disc = certified.info["discretization"]
    assert disc["converged"] and disc["path_violation"] < 1e-3
    assert certified.objective >= free.objective * (1 - 5e-4)

_THREADS = """
import json, sys
sys.path.insert(0, {root!r})
from testbed import compile_file
from testbed.optimal.globalize import optimize
from testbed.optimal.launch import make_spec
m = compile_file({cfg!r}, params="calibrated")
s = optimize(m, make_spec(("BRK", "SEA"), tf=1.0), n_starts=4, suffixes=False, ladder=False)
print(json.dumps([s.objective, s.durations]))
"""


@pytest.mark.slow
def test_the_optimum_does_not_depend_on_omp_num_threads():
    code = _THREADS.format(root=str(ROOT), cfg=str(CONFIGS / "bsa.tb"))
    outs = []
    for threads in ("1", None):
        env = dict(os.environ)
        env.pop("OMP_NUM_THREADS", None)
        env.pop("OPENBLAS_NUM_THREADS", None)
        if threads:
            env["OMP_NUM_THREADS"] = threads
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
        assert r.returncode == 0, r.stderr
        outs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    assert outs[0][0] == pytest.approx(outs[1][0], rel=1e-9)
    assert outs[0][1] == pytest.approx(outs[1][1], abs=1e-7)


def test_collapsed_phase_is_said_plainly():
    from testbed.optimal.transcription import Solution

    spec = make_spec(("BRK", "SEA"), tf=1.0)
    sol = Solution(spec, "m", "Solve_Succeeded", 1.0, 1.0, [], [2e-4, 0.9998], 1, 0.1, np.zeros(1))
    assert sol.collapsed == ["BRK"]
    assert sol.label == "BRK→SEA (BRK collapsed: same as SEA)"
    sol.durations = [0.3, 0.7]
    assert sol.collapsed == [] and sol.label == "BRK→SEA"


# --- issue 9 regression cases ------------------------------------------------------------

STIFF_HEAVY = "M-S-B-C-L\nS: Spring(K = 25 N*m/rad)\nL: Link(L = 0.08 kg*m^2, L_m = 1.6 kg)"


@pytest.mark.slow
def test_stiffer_spring_heavier_link_single_solves_find_the_brake_phase():
    """Issue 9: BRK,SEA at t_f = 0.6 returned 4.477 with BRK collapsed (30 starts: 4.635, BRK 0.261 s),
    and SEA alone 4.040, below the SEA-only trajectory of that first solve."""
    model = compiled(STIFF_HEAVY, "calibrated").model
    brk_sea = solve_launch(model, make_spec(("BRK", "SEA"), tf=0.6))
    sea = solve_launch(model, make_spec(("SEA",), tf=0.6))
    many = optimize(model, make_spec(("BRK", "SEA"), tf=0.6), n_starts=30, suffixes=False, ladder=False,
                    refine=True)
    assert brk_sea.objective >= many.objective * (1 - 1e-3)
    assert brk_sea.objective >= sea.objective - 1e-6
    assert brk_sea.durations[0] > 0.1 and not brk_sea.collapsed
    # SEA alone is at least the SEA-only solution the BRK,SEA solve embedded, on the grid both were
    # found on (the embedded baseline is a default-grid value; the refined one is a fine grid's)
    assert sea.info["discretization"]["rounds"][0]["objective"] >= brk_sea.info["baseline"]["objective"] * (1 - 1e-3)


def _fine_reference(model, spec_kw, n_starts=30):
    """Best of many starts on a fine grid (80 intervals), then refined: an independent reference."""
    from testbed.optimal.problem import Collocation, OcpSpec
    from testbed.optimal.refine import refine

    spec = OcpSpec(("SEA",), collocation=Collocation("radau", 3, 80), **spec_kw)
    return refine(model, optimize(model, spec, n_starts=n_starts, ladder=False)).objective


@pytest.mark.slow
@pytest.mark.parametrize("spec_kw", [dict(tf=0.4), dict(tf_max=0.5, q0=0.5235987755982988)],
                         ids=["tf=0.4", "q0=30deg"])
def test_sea_only_reaches_the_fine_grid_many_start_optimum(bsa_cal, spec_kw):
    """Issue 9: SEA-only was about 1 % low on 20 intervals (3.689 at t_f = 0.4, 4.789 at q0 = 30 deg)."""
    sol = solve_launch(bsa_cal, make_spec(("SEA",), **spec_kw))
    ref = _fine_reference(bsa_cal, spec_kw)
    assert sol.objective >= ref * (1 - 1e-3)
    disc = sol.info["discretization"]
    assert disc["converged"] and disc["error_estimate"] < 5e-4
    assert disc["path_violation"] < 1e-3 and sol.info["simulation"]["mismatch"] < 1e-3


@pytest.mark.slow
def test_refinement_converges_to_the_fine_grid_value():
    from testbed import compile_file
    from testbed.optimal.problem import Collocation, OcpSpec
    from testbed.optimal.refine import refine

    # SEA at t_f = 0.5 s: 8 intervals are 0.5 % low.  (At 0.4 s the landscape has basins 0.1-0.2 %
    # apart that trade places from grid to grid: the refinement from 8 intervals ends at 3.6906,
    # 0.13 % below the fine-grid many-start value 3.6954, with testbed's LDL^T; 3.6936 with MUMPS.)
    model = compile_file(CONFIGS / "sea.tb", params="calibrated")
    coarse = optimize(model, OcpSpec(("SEA",), tf=0.5, collocation=Collocation("radau", 3, 8)), n_starts=8)
    fine = refine(model, coarse)
    # independent: many starts directly on a fine grid
    ref = optimize(model, OcpSpec(("SEA",), tf=0.5, collocation=Collocation("radau", 3, 256)), n_starts=12)
    assert abs(coarse.objective - ref.objective) > 5e-4 * ref.objective  # the coarse grid is not enough
    assert abs(fine.objective - ref.objective) < 5e-4 * ref.objective
    assert fine.info["discretization"]["converged"]


def _rules(model, tfs, seq, suffix):
    """Single solves: non-decreasing in t_f, and the sequence never below its suffix."""
    vals = [solve_launch(model, make_spec(seq, tf=tf), check=False).objective for tf in tfs]
    assert all(b >= a * (1 - 1e-3) for a, b in zip(vals, vals[1:])), vals
    suf = solve_launch(model, make_spec(suffix, tf=tfs[-1]), check=False).objective
    assert vals[-1] >= suf * (1 - 1e-3)


@pytest.mark.slow
def test_consistency_rules_on_single_solves_of_other_configs():
    from testbed import compile_file

    _rules(compile_file(CONFIGS / "clutched_sea.tb"), (0.3, 0.5), ("DEC", "SEA"), ("SEA",))
    heavy = compiled(STIFF_HEAVY, "calibrated").model
    _rules(heavy, (0.4, 0.6), ("BRK", "SEA"), ("SEA",))
    q0 = 0.5235987755982988
    stg = solve_launch(heavy, make_spec(("STG", "SEA"), tf_max=0.5, q0=q0), check=False)
    sea = solve_launch(heavy, make_spec(("SEA",), tf_max=0.5, q0=q0), check=False)
    assert stg.objective >= sea.objective * (1 - 1e-3)


def test_a_phase_held_at_zero_length_leaves_the_suffix_problem(bsa_cal):
    """`Ocp.solve(zero_phases=...)`: BRK->SEA with BRK held at zero length is SEA-only on the
    same grid (the track the mesh refinement keeps beside a sequence's best)."""
    from testbed.optimal.problem import Collocation, OcpSpec
    from testbed.optimal.refine import cached_ocp

    grid = Collocation("radau", 3, 30)
    sea = optimize(bsa_cal, OcpSpec(("SEA",), tf=0.5, collocation=grid), n_starts=4)
    two = cached_ocp(bsa_cal, OcpSpec(("BRK", "SEA"), tf=0.5, collocation=(Collocation("radau", 3, 10), grid)))
    held = two.solve(guess=embed(sea.phases, ("BRK", "SEA")), variant="warm", zero_phases=(0,))
    assert held.durations[0] == 0.0 and held.objective == pytest.approx(sea.objective, rel=1e-6)


@pytest.mark.slow
def test_a_refined_sequence_is_not_below_its_refined_suffix():
    """The clutched SEA (a torque-source motor whose velocity bound needs a fine grid: its
    refinement stops unconverged at the cap): DEC->SEA refined alone ended at 5.8583 rad/s,
    below SEA refined (5.8960); the refinement now re-solves the suffix's own problem beside
    the best on every grid."""
    from testbed import compile_file

    model = compile_file(CONFIGS / "clutched_sea.tb", params="calibrated")
    seq = solve_launch(model, make_spec(("DEC", "SEA"), tf=1.0, model=model), check=False)
    sea = solve_launch(model, make_spec(("SEA",), tf=1.0, model=model), check=False)
    assert seq.objective >= sea.objective * (1 - 1e-4), (seq.objective, sea.objective)
    assert any("suffix_embedding" in r for r in seq.info["discretization"]["rounds"])


@pytest.mark.slow
@pytest.mark.ci
def test_a_refined_sequence_ending_in_a_coasting_mode_is_not_below_its_refined_prefix():
    """A user's BSA with a soft spring and a light link at t_f = 0.7 s: SEA->DEC and SEA->STG,
    refined alone, ended at 3.0622 and 3.0566 rad/s against SEA's 3.0776 (each phase of a
    coasting mode collapsed: the same trajectory); the refinement now refines the prefix too
    and takes its refined trajectory where it is better."""
    from testbed import compile_text

    text = "M-S-B-C-L\nS: Spring(K = 8 N*m/rad)\nL: Link(L = 0.03 kg*m^2, L_m = 1.0 kg)\n"
    model = compile_text(text, "soft_light.tb", params="calibrated")
    sea = solve_launch(model, make_spec(("SEA",), tf=0.7, model=model), check=False)
    dec = solve_launch(model, make_spec(("SEA", "DEC"), tf=0.7, model=model), check=False)
    assert dec.objective >= sea.objective * (1 - 1e-4), (dec.objective, sea.objective)
    assert any("prefix_refined" in r for r in dec.info["discretization"]["rounds"])


def test_final_grid_agreement_raises_the_confidence():
    from testbed.optimal.refine import _certify_on_final_grid
    from testbed.optimal.transcription import Solution

    sol = Solution(make_spec(("SEA",), tf=1.0), "m", "Solve_Succeeded", 2.0, 2.0, [], [1.0], 1, 0.1, np.zeros(1))
    sol.info["certificate"] = {"agree": 1, "confidence": "low"}
    _certify_on_final_grid(sol, [{"grid": [40]}, {"grid": [160], "basin_values": [2.0, 1.9995, 1.997, 1.5]}])
    assert sol.info["certificate"]["agree_final_grid"] == 2 and sol.info["certificate"]["confidence"] == "medium"
    _certify_on_final_grid(sol, [{"grid": [160], "basin_values": [2.0, 1.99995, 1.9999]}])
    assert sol.info["certificate"]["confidence"] == "high" and sol.info["certificate"]["basins_final_grid"] == 3


@pytest.mark.slow
def test_three_phase_solve_finds_the_swing_catch_launch(bsa_cal):
    """SEA->BRK->SEA at t_f = 1 s: swing up, catch near the apex, charge, release. The charge-first
    starts alone stayed at BRK->SEA's value (5.887); the search found 6.59 from a sibling."""
    three = solve_launch(bsa_cal, make_spec(("SEA", "BRK", "SEA"), tf=1.0))
    two = solve_launch(bsa_cal, make_spec(("BRK", "SEA"), tf=1.0), check=False)
    assert three.objective > 1.05 * two.objective
    assert three.info["simulation"]["mismatch"] < 1e-3
    en = three.info["energy"]
    assert abs(en["impact_loss"]) < 1e-2 * en["motor_work"] and abs(en["relative_residual"]) < 1e-3


def test_lbfgs_starts_run_the_quasi_newton_hessian_and_are_kept_apart(bsa_cal):
    from testbed.optimal.globalize import Start, _distinct, rollout_starts, solve_point, solve_start
    from testbed.optimal.refine import cached_ocp
    from testbed.optimal.transcription import LBFGS_ITERATIONS

    spec = make_spec(("SEA",), tf=0.4)
    ocp = cached_ocp(bsa_cal, spec)
    p = ocp.params()
    law = rollout_starts(bsa_cal, p, spec, n_max=1)[0]
    twins = [law, Start(law.label + "/lbfgs", law.phases, "lbfgs")]
    assert _distinct(twins)[0] == twins  # the same guess with another Hessian is another start
    sol = solve_point(ocp, p, spec, twins)
    assert [r["start"] for r in sol.info["starts"]] == [law.label, law.label + "/lbfgs"]
    quasi = ocp.solve(p, law.phases, spec=spec, variant="lbfgs", raise_on_failure=False)
    assert ocp._solver("lbfgs").stats()["n_call_nlp_hess_l"] == 0  # no exact Hessian evaluated
    assert quasi.iterations <= LBFGS_ITERATIONS
    ocp.solve(p, law.phases, spec=spec)
    assert ocp._solver("fast").stats()["n_call_nlp_hess_l"] > 0
    # an L-BFGS run cut at its iteration limit is finished by the exact Hessian from where it stopped
    done = solve_start(ocp, p, spec, twins[1])
    assert done.success
    if not quasi.success:
        assert done.info["variant"] == "lbfgs+warm" and done.iterations > quasi.iterations


def test_a_single_solve_is_not_below_what_its_own_laws_reach_with_either_hessian(bsa_cal):
    # SEA-only at t_f = 1 s: the exact Hessian's starts and the continuation ladder stopped at
    # 5.8217 rad/s; the same rollout laws solved with an L-BFGS Hessian reach 5.8786
    from testbed.optimal.globalize import rollout_starts
    from testbed.optimal.refine import cached_ocp

    spec = make_spec(("SEA",), tf=1.0)
    ocp = cached_ocp(bsa_cal, spec)
    p = ocp.params()
    reached = [s.objective for st in rollout_starts(bsa_cal, p, spec, n_max=8) for variant in ("fast", "lbfgs")
               if (s := ocp.solve(p, st.phases, spec=spec, raise_on_failure=False, variant=variant)).success]
    sol = optimize(bsa_cal, spec)
    assert sol.objective >= max(reached) * (1 - 1e-3), (sol.objective, sorted(reached)[-3:])


def test_a_single_solve_embeds_its_prefix(bsa_cal):
    # SEA->DEC: no suffix can launch (DEC alone), so nothing structural reached SEA's basin and
    # the solve stopped at 4.62 rad/s; a start from SEA's own solution, DEC at zero length, gets
    # more (5.24 on the model-less grid [10, 40], where SEA is a leading phase on 10 intervals)
    from testbed.optimal.globalize import embed_prefix
    from testbed.optimal.refine import cached_ocp

    seq = ("SEA", "DEC")
    sea = optimize(bsa_cal, make_spec(seq[:1], tf=1.0))
    spec = make_spec(seq, tf=1.0)
    ocp = cached_ocp(bsa_cal, spec)
    direct = ocp.solve(ocp.params(), embed_prefix(sea.phases, seq), spec=spec, raise_on_failure=False)
    assert direct.success
    sol = optimize(bsa_cal, spec)
    assert "prefix-embedding" in [r["start"] for r in sol.info["starts"]]
    assert sol.info["prefix"]["objective"] == pytest.approx(sea.objective, rel=1e-9)
    assert sol.objective >= direct.objective * (1 - 1e-3)


def test_a_sequence_ending_in_a_coasting_mode_is_not_below_its_prefix(bsa_cal):
    """SEA->DEC and SEA->STG on the default grid (SEA, the launch phase, on its 40 intervals):
    at least SEA-only's value; on [10, 40] SEA->DEC stopped at 5.24 against SEA's 5.8786, so
    the search ranked every sequence ending in DEC or STG low."""
    sea = optimize(bsa_cal, make_spec(("SEA",), tf=1.0, model=bsa_cal))
    for seq in (("SEA", "DEC"), ("SEA", "STG")):
        spec = make_spec(seq, tf=1.0, model=bsa_cal)
        assert [c.intervals for c in spec.collocation] == [40, 10]
        sol = optimize(bsa_cal, spec)
        assert sol.objective >= sea.objective * (1 - 1e-3), (seq, sol.objective, sea.objective)


def test_an_embedded_prefix_is_attained_only_with_the_switch_reset(bsa_cal):
    """SEA's solution with STG appended at zero length: feasible (so a floor) with SEA's value
    once the brake's reset is applied to the appended state; without it the reset rows fail."""
    from testbed.optimal.globalize import embed_prefix, rollout_starts
    from testbed.optimal.refine import cached_ocp

    sea_spec = make_spec(("SEA",), tf=1.0, model=bsa_cal)
    sea_ocp = cached_ocp(bsa_cal, sea_spec)
    p = sea_ocp.params()
    sea = sea_ocp.solve(p, rollout_starts(bsa_cal, p, sea_spec, n_max=1)[0].phases)
    spec = make_spec(("SEA", "STG"), tf=1.0, model=bsa_cal)
    ocp = cached_ocp(bsa_cal, spec)
    reset = lambda mode, x: bsa_cal.g(mode)(x, p)  # noqa: E731
    with_reset = embed_prefix(sea.phases, spec.sequence, reset=reset)
    assert ocp.attained(with_reset, p) == pytest.approx(sea.objective, rel=1e-9)
    psi_dot = bsa_cal.state_names.index("psi_dot")
    assert with_reset[-1].x[0, psi_dot] == pytest.approx(0.0, abs=1e-12)  # the brake holds the shaft
    plain = embed_prefix(sea.phases, spec.sequence)
    assert abs(plain[-1].x[0, psi_dot]) > 1.0  # it turned with the link until the switch
    assert ocp.attained(plain, p) is None


def test_shared_optima_give_a_suffix_already_globalized_the_same_answer(bsa_cal, monkeypatch):
    """Inside `shared_optima`, SEA after BRK->SEA (whose suffix it is) is not globalized again:
    the same optimum as a solve of SEA alone, with no Ipopt run."""
    from testbed.optimal import transcription
    from testbed.optimal.globalize import shared_optima

    monkeypatch.setattr("testbed.optimal.parallel._ONE", [True])  # every Ipopt run counted here
    sea_spec = make_spec(("SEA",), tf=0.3, model=bsa_cal)
    alone = optimize(bsa_cal, sea_spec)
    runs = []
    solve = transcription.Ocp.solve
    monkeypatch.setattr(transcription.Ocp, "solve", lambda self, *a, **k: runs.append(1) or solve(self, *a, **k))
    with shared_optima():
        both = optimize(bsa_cal, make_spec(("BRK", "SEA"), tf=0.3, model=bsa_cal))
        before = len(runs)
        again = optimize(bsa_cal, sea_spec)
        assert len(runs) == before  # found, not solved
        again.info["certificate"]["touched"] = True  # a copy: the shared one stays as it was
        assert "touched" not in optimize(bsa_cal, sea_spec).info["certificate"]
    assert both.objective >= alone.objective - 1e-9
    assert again.objective == alone.objective and again.durations == alone.durations
    assert again.info["effort"] == alone.info["effort"]
    after = len(runs)
    optimize(bsa_cal, sea_spec)  # outside, solved again
    assert len(runs) > after
    monkeypatch.setattr("testbed.optimal.parallel._ONE", [])
    with shared_optima():  # the suffix solved in a helper process is shared by its caller
        from testbed.optimal import globalize

        optimize(bsa_cal, make_spec(("BRK", "SEA"), tf=0.3, model=bsa_cal))
        shared = [sol for key, sol in globalize._SHARED[-1].items() if sol.sequence == ("SEA",)]
        assert len(shared) == 1 and shared[0].objective == alone.objective


def test_a_free_final_time_stops_where_a_rollout_peaks():
    """M-B-C-S-L (torque-source motor), brake and clutch engaged from q0 = 30 deg, t_f <= 0.5 s:
    the link swings on the spring, passes 0.719 rad/s at 0.089 s and is stopped by friction by
    0.3 s.  Every rollout ran to 0.5 or 0.3 s and Ipopt never shortened one: -0.0065 rad/s with
    "confidence high", below the 0.7192 that t_f <= 0.2 s gives (a larger bound cannot give less)."""
    import math

    from testbed import compile_text

    model = compile_text("M-B-C-S-L\nM: Motor(source = torque)\nS: Spring(input = b)\nL: Link(a = rigid)\n",
                         "c02.tb", params="calibrated")
    mode = next(m.name for m in model.modes if set(m.engaged) == {"B", "C"})
    wide = solve_launch(model, make_spec((mode,), tf_max=0.5, q0=math.radians(30), model=model), refine=False)
    short = solve_launch(model, make_spec((mode,), tf_max=0.2, q0=math.radians(30), model=model), refine=False)
    assert wide.objective >= short.objective * (1 - 1e-3) and wide.objective > 0.7, (wide.objective, short.objective)
    assert any(r["start"].endswith("/peak") for r in wide.info["starts"])


@pytest.mark.slow
@pytest.mark.ci
def test_a_long_horizon_is_refined_to_its_launchs_density(bsa_cal):
    """SEA-only got worse as t_f grew (5.8874 rad/s at 1 s, 5.8819 at 5 s, NOT converged): the
    refinement's cap of 320 intervals a phase gave the 5 s horizon 64 a second, where its launch
    (its last second; the rest is spent at rest) needs 320.  The cap is per second of horizon now."""
    one = solve_launch(bsa_cal, make_spec(("SEA",), tf=1.0, model=bsa_cal))
    five = solve_launch(bsa_cal, make_spec(("SEA",), tf=5.0, model=bsa_cal))
    assert five.info["discretization"]["converged"]
    assert five.info["discretization"]["grid"][0] > 320
    assert five.objective >= one.objective * (1 - 5e-4)  # non-decreasing in t_f, within the grids' error


def test_a_sequence_is_not_below_itself_with_a_middle_phase_collapsed(bsa_cal):
    """STG->DEC->SEA at t_f = 0.5 s had stopped at 4.8075 rad/s with confidence high, where STG->SEA
    (its DEC at zero length) reaches 5.7121: its starts now include the sequence without the
    middle phase, embedded (`embed_middle`), and that is its floor where it is feasible."""
    from testbed.optimal.globalize import embed_middle

    three = solve_launch(bsa_cal, make_spec(("STG", "DEC", "SEA"), tf=0.5, model=bsa_cal), refine=False)
    two = solve_launch(bsa_cal, make_spec(("STG", "SEA"), tf=0.5, model=bsa_cal), refine=False)
    assert three.objective >= two.objective - 1e-6 * abs(two.objective)
    assert "middle-embedding" in three.info["certificate"]["embeddings"]
    # the embedding keeps the other phases and puts DEC, at zero length, in its reset's state
    ph = embed_middle(two.phases, ("STG", "DEC", "SEA"), 1,
                      reset=lambda mode, x: bsa_cal.g(mode)(x, two.params))
    assert [p.mode for p in ph] == ["STG", "DEC", "SEA"] and ph[1].duration == 0.0
    assert ph[0] is two.phases[0] and ph[2] is two.phases[1]
    assert embed_middle(two.phases, ("STG", "DEC", "SEA"), 0) is None  # not a middle phase
