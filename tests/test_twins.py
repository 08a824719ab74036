"""Twin first modes: modes that move alike from the start state make one problem.

From rest at the bottom the BSA's BRK (brake and clutch) and STG (brake alone) both hold the
link and charge the spring against the brake, so BRK->SEA and STG->SEA are one problem
(`testbed.optimal.globalize.rest_twins`); on configs/two_springs.tb B_C->SEA had ended 0.8 %
below B->SEA at t_f = 0.7 s because Ipopt took the same starts into other basins of the two
NLPs.  The checks here are independent of the detection: the twins' dynamics are simulated
under a command the detection never uses, and the relabelled trajectory is checked against
the asked sequence's own NLP and simulation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import CONFIGS
from testbed.optimal.globalize import rest_twins
from testbed.optimal.launch import make_spec, solve_launch
from testbed.optimal.problem import params_vector, spec_data
from testbed.optimal.refine import cached_ocp
from testbed.optimal.simulate import verify

Q30 = math.radians(30)


@pytest.fixture(scope="module")
def bsa():
    from testbed.compiler import compile_file
    return compile_file(CONFIGS / "bsa.tb", params="calibrated")


def _simulate(model, mode, x0, p, u, T=0.6, n=600):
    """Explicit RK4 of `mode` under the command u(t) (independent of the rollout laws)."""
    f = model.f(mode)
    x, h, out = np.array(x0, dtype=float), T / n, []
    for k in range(n):
        t = k * h
        k1 = np.array(f(x, u(t), p)).ravel()
        k2 = np.array(f(x + h / 2 * k1, u(t + h / 2), p)).ravel()
        k3 = np.array(f(x + h / 2 * k2, u(t + h / 2), p)).ravel()
        k4 = np.array(f(x + h * k3, u(t + h), p)).ravel()
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.array(out)


def test_brake_modes_are_twins_from_rest_only(bsa):
    p = params_vector(bsa, None)
    assert rest_twins(bsa, make_spec(("BRK", "SEA"), tf=1.0, model=bsa), p) == ("STG", "BRK")
    assert rest_twins(bsa, make_spec(("STG", "SEA"), tf=1.0, model=bsa), p) == ("STG", "BRK")
    # the link hangs at 30 deg: STG lets it fall, BRK holds it
    assert rest_twins(bsa, make_spec(("BRK", "SEA"), tf_max=0.5, q0=Q30, model=bsa), p) == ("BRK",)
    assert rest_twins(bsa, make_spec(("SEA",), tf=1.0, model=bsa), p) == ("SEA",)
    assert rest_twins(bsa, make_spec(("DEC", "SEA"), tf=1.0, model=bsa), p) == ("DEC",)
    # independently: a command the detection never tries (a chirp within the bound)
    data = spec_data(bsa, make_spec(("BRK", "SEA"), tf=1.0, model=bsa), p)
    u = lambda t: 0.9 * data.u_max * math.sin(7 * t + 20 * t * t)  # noqa: E731
    brk, stg = (_simulate(bsa, m, data.x0, p, u) for m in ("BRK", "STG"))
    assert np.max(np.abs(brk - stg)) < 1e-12
    assert np.max(np.abs(brk[:, data.theta_index])) > 0.1  # the motor did move
    at30 = spec_data(bsa, make_spec(("BRK", "SEA"), tf_max=0.5, q0=Q30, model=bsa), p)
    assert np.max(np.abs(_simulate(bsa, "BRK", at30.x0, p, u) - _simulate(bsa, "STG", at30.x0, p, u))) > 1e-2


def test_twin_solution_is_the_asked_sequences_own(bsa):
    spec = make_spec(("BRK", "SEA"), tf=0.5, model=bsa)
    sol = solve_launch(bsa, spec, refine=False, check=False)
    other = solve_launch(bsa, make_spec(("STG", "SEA"), tf=0.5, model=bsa), refine=False, check=False)
    assert sol.sequence == ("BRK", "SEA") and sol.phases[0].mode == "BRK"
    assert other.sequence == ("STG", "SEA") and other.phases[0].mode == "STG"
    assert sol.info["twins"]["modes"] == ["STG", "BRK"]
    assert sol.objective == pytest.approx(other.objective, rel=1e-12)  # one computation
    # the trajectory satisfies BRK->SEA's own NLP (every row and bound) with that value
    value = cached_ocp(bsa, spec).attained(sol.phases, sol.params, spec, tol=1e-6)
    assert value == pytest.approx(sol.objective, rel=1e-6)
    # and the 1 kHz simulation of BRK->SEA's commands reaches it
    assert verify(bsa, sol)["mismatch"] < 2e-3
    # the CSV's header says which trajectory it is, as the summary does
    from testbed.report.writers import csv_header
    assert any(line.startswith("twins: STG and BRK move alike") and line.endswith("this is STG→SEA's trajectory")
               for line in csv_header(bsa, sol))
    # the JSON spells every sequence for machines (its twin labels had been BRK→SEA's)
    import json

    from testbed.report.writers import summary
    text = json.dumps(summary(sol), default=float)
    assert "→" not in text and "\\u2192" not in text
    record = json.loads(text)
    assert record["label"] == "BRK->SEA" and record["twins"]["solved_as"] == "STG->SEA"
    assert list(record["twins"]["objectives"]) == ["STG->SEA"]


def test_no_twins_at_an_angle_keeps_the_solve(bsa):
    sol = solve_launch(bsa, make_spec(("BRK", "SEA"), tf_max=0.3, q0=Q30, model=bsa), refine=False, check=False,
                       n_starts=4)
    assert "twins" not in sol.info


@pytest.mark.slow
@pytest.mark.ci
def test_two_springs_twins_give_one_answer():
    """The regression: B_C->SEA at t_f = 0.7 s had ended at 4.1325 rad/s in its own NLP while
    B->SEA reached 4.1664 (and `search`, polishing one from the other, said 4.1666)."""
    from testbed.compiler import compile_file
    model = compile_file(CONFIGS / "two_springs.tb", params="calibrated")
    sols = {seq: solve_launch(model, make_spec(seq, tf=0.7, model=model)) for seq in (("B", "SEA"), ("B_C", "SEA"))}
    a, b = sols[("B", "SEA")], sols[("B_C", "SEA")]
    assert b.sequence == ("B_C", "SEA") and b.phases[0].mode == "B_C"
    assert a.objective == pytest.approx(b.objective, rel=1e-9)
    assert b.objective > 4.16
    assert b.info["simulation"]["mismatch"] < 1e-3
    assert b.info["twins"]["solved_as"] == "B→SEA"


def test_an_arms_twins_and_their_cap():
    """An arm's modes name every joint's mode: from rest BRK|BRK has four twins (each joint's
    BRK or STG); its rollouts drive both motors (nu = 2).  At most `TWIN_SOLVES` are solved."""
    from testbed.compiler import compile_file
    from testbed.optimal.globalize import TWIN_SOLVES
    arm = compile_file(CONFIGS / "arm2_bsa.tb", params="calibrated")
    spec = make_spec(("BRK|BRK", "SEA|SEA"), tf=0.5, model=arm)
    assert rest_twins(arm, spec, params_vector(arm, None)) == ("STG|STG", "STG|BRK", "BRK|STG", "BRK|BRK")
    sol = solve_launch(arm, spec, refine=False, check=False, n_starts=2)
    assert sol.sequence == ("BRK|BRK", "SEA|SEA") and sol.phases[0].mode == "BRK|BRK"
    assert len(sol.info["twins"]["objectives"]) <= TWIN_SOLVES


def test_agreeing_twins_count_in_the_confidence():
    """A twin sequence globalized in its own NLP that reaches the best value is one more
    independent agreement; one that ends in another basin adds none."""
    from types import SimpleNamespace

    from testbed.optimal.globalize import _count_twins
    from testbed.report.writers import certificate_text

    def sol(value, cert=None):
        return SimpleNamespace(objective=value, info={} if cert is None else {"certificate": cert})

    best = sol(5.0, {"agree": 1, "starts": 9, "second_basin": 4.9, "embeddings": [], "confidence": "low"})
    _count_twins(best, [sol(4.9996), best])
    cert = best.info["certificate"]
    assert (cert["twins_agree"], cert["twins_solved"], cert["confidence"]) == (2, 2, "medium")
    assert "2 of 2 twin sequences agree" in certificate_text(cert)
    other = sol(5.0, {"agree": 1, "agree_final_grid": 2, "confidence": "medium"})
    _count_twins(other, [other, sol(4.98)])
    assert (other.info["certificate"]["twins_agree"], other.info["certificate"]["confidence"]) == (1, "medium")
    alone = sol(5.0, {"agree": 1, "confidence": "low"})
    _count_twins(alone, [alone])
    assert "twins_agree" not in alone.info["certificate"]


def test_a_continued_sweep_point_globalizes_one_twin(bsa):
    """A sweep's point continued from its neighbour had globalized BRK->SEA's second twin in its own
    NLP whenever the first was not certified high: a third of the BSA t_f sweep's work, for the
    same value (the continuation is the second opinion).  A single solve still tries both."""
    from testbed.studies.sweep import sweep

    first, second = sweep(bsa, ("BRK", "SEA"), "tf", [0.3, 0.4]).solutions
    assert list(second.info["twins"]["objectives"]) == ["STG→SEA"]
    assert second.info["certificate"]["confidence"] != "high"  # so a single solve would go on to BRK->SEA
    assert second.objective >= first.objective - 1e-9
    assert second.sequence == ("BRK", "SEA") and second.phases[0].mode == "BRK"
