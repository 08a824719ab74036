"""Energy audit: motor work = Δ energy + friction + impact losses."""

import math

import pytest

from testbed.optimal.audit import energy_audit
from testbed.optimal.launch import make_spec
from testbed.optimal.globalize import optimize

from conftest import compiled


@pytest.mark.slow
@pytest.mark.ci
@pytest.mark.parametrize("sequence, kw", [(("BRK", "SEA"), {"tf": 1.0}), (("STG", "SEA"), {"tf_max": 0.5, "q0": math.radians(30)})])
def test_energy_audit_closes_on_the_paper_experiments(sequence, kw):
    model = compiled("M-S-B-C-L", "calibrated").model
    sol = optimize(model, make_spec(sequence, **kw))
    audit = energy_audit(model, sol)
    assert audit["relative_residual"] < 0.01
    assert audit["friction_loss"] > 0 and audit["motor_work"] > 0
    # each impact loss equals the plastic-impact formula, by hand for the BSA entering SEA:
    # ΔE = 1/2 J_s J_l / (J_s + J_l) (psi_dot - q_dot)^2
    P = dict(zip(model.param_names, sol.params))
    Js = P["S.S_o"] + P["S.T_i"] + P["S.T_o"] + P["B.B"] + P["C.C_i"]
    Jl = P["L.L"]
    (imp,) = audit["impact_losses"]
    x = sol.phases[0].x[-1]
    dpsi, dq = x[3], x[4]
    assert imp["entering"] == "SEA"
    assert imp["loss"] == pytest.approx(0.5 * Js * Jl / (Js + Jl) * (dpsi - dq) ** 2, rel=1e-6, abs=1e-9)
