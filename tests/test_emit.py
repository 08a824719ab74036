"""Stage 5: emit — CasADi Functions that equal the sympy expressions they come from.

The reference is sympy's own numeric evaluation of each mode's f, lambda and g
(`lambdify` with numpy), an evaluation path independent of emit's translator.
"""

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from conftest import compiled
from testbed.compiler.emit import _Translator, emit
from testbed.errors import MechanicsError
from testbed.model import MotorSource

CHAINS = [
    "M-S-B-C-L",
    "M-S-L\nL: Link(a = rigid)",
    "M-C-S-L\nS: Spring(input = b)\nM: Motor(source = torque)\nL: Link(a = rigid)",
    "M-S-B-C-S-L\nS2: Spring(input = b)\nL: Link(a = rigid)",
]


def flat(value):
    return ca.DM(value).full().ravel()


@pytest.mark.parametrize("hysteresis", [False, True], ids=["plain", "hysteresis"])
@pytest.mark.parametrize("text", CHAINS, ids=["bsa", "sea", "clutched-torque", "two-springs"])
def test_functions_equal_sympy_at_seeded_points(text, hysteresis):
    c = compiled(text, hysteresis=hysteresis)
    mech, model = c.mechanics, c.model
    rng = np.random.default_rng(7)
    args = (list(mech.x), mech.u, list(mech.p))
    for mode in mech.modes:
        f_ref = sp.lambdify(args, mode.f, "numpy")
        g_ref = sp.lambdify((list(mech.x), list(mech.p)), mode.g, "numpy")
        lam_ref = sp.lambdify(args, mode.lam, "numpy") if mode.lam.rows else None
        for _ in range(4):
            x = rng.normal(0.0, 0.7, model.nx)
            u = float(rng.normal())
            p = model.p0() * rng.uniform(0.5, 2.0, model.n_params)
            assert flat(model.f(mode.name)(x, u, p)) == pytest.approx(np.ravel(f_ref(x, u, p)), rel=1e-10, abs=1e-12)
            assert flat(model.g(mode.name)(x, p)) == pytest.approx(np.ravel(g_ref(x, p)), rel=1e-10, abs=1e-12)
            lam = flat(model.lam(mode.name)(x, u, p))
            if lam_ref is None:
                assert lam.size == 0
            else:
                assert lam == pytest.approx(np.ravel(lam_ref(x, u, p)), rel=1e-10, abs=1e-12)


def test_outputs_and_power_equal_sympy():
    c = compiled("M-S-B-C-L")
    mech, model = c.mechanics, c.model
    rng = np.random.default_rng(3)
    args = (list(mech.x), mech.u, list(mech.p))
    refs = [sp.lambdify(args, e, "numpy") for e in (mech.phi, mech.tau_s, mech.kinetic, mech.potential,
                                                      mech.motor_power, mech.friction_power)]
    x, u, p = rng.normal(size=model.nx), 0.4, model.p0()
    phi, tau_s, ekin, epot = (flat(v) for v in model.functions["outputs"](x, u, p))
    pm, pf = (flat(v) for v in model.functions["power"](x, u, p))
    got = [phi, tau_s, ekin, epot, pm, pf]
    for value, ref in zip(got, refs):
        assert value == pytest.approx(np.ravel(ref(x, u, p)), rel=1e-12)


def test_signatures_names_and_limits():
    model = compiled("M-S-B-C-L").model
    names = {f"{kind}_{m}" for m in model.mode_names for kind in ("f", "lambda", "g")} | {"outputs", "power"}
    assert set(model.functions) == names
    f = model.functions["f_SEA"]
    assert [f.name_in(i) for i in range(3)] == ["x", "u", "p"] and f.name_out(0) == "xdot"
    assert (f.size1_in(0), f.size1_in(2), f.size1_out(0)) == (model.nx, model.n_params, model.nx)
    g = model.functions["g_BRK"]
    assert [g.name_in(i) for i in range(2)] == ["x", "p"] and g.name_out(0) == "x_plus"
    assert model.functions["lambda_BRK"].size1_out(0) == 2 and model.functions["lambda_DEC"].size1_out(0) == 0
    assert model.motor_source is MotorSource.VELOCITY and model.control_names == ["u"]
    assert model.limits == {"theta": "M.theta_max", "u": "M.u_max"}
    assert model.state_names[model.link_velocity_index] == "q_dot" and model.state_names[model.link_angle_index] == "q"
    torque = compiled("M-C-S-L\nS: Spring(input = b)\nM: Motor(source = torque)\nL: Link(a = rigid)").model
    assert torque.motor_source is MotorSource.TORQUE and torque.control_names == ["tau_m"]
    assert torque.limits == {"theta": "M.theta_max", "u": "M.tau_max", "theta_dot": "M.u_max"}
    assert torque.options["control"] == "u = tau_m"


def test_emit_is_deterministic():
    c = compiled("M-S-B-C-L")
    again = emit(c.mechanics)
    assert again.to_json() == c.model.to_json()


def test_translator_keeps_shared_subexpressions_and_covers_the_functions_it_names():
    a, b = sp.symbols("a b", real=True)
    sa, sb = ca.SX.sym("a"), ca.SX.sym("b")
    tr = _Translator({a: sa, b: sb})
    expr = sp.sin(a * b) + sp.cos(a * b) ** 2 + sp.tanh(a) / b + sp.Abs(b) * sp.sqrt(a ** 2 + 1) + sp.exp(-a) * sp.sign(b)
    fn = ca.Function("e", [sa, sb], [tr(expr)])
    ref = sp.lambdify((a, b), expr, "numpy")
    for va, vb in [(0.3, -1.2), (-2.0, 0.7), (1.5, 2.5)]:
        assert float(fn(va, vb)) == pytest.approx(ref(va, vb), rel=1e-13)
    assert tr(a * b) is tr(a * b)  # memo: one SX node per sympy subexpression
    with pytest.raises(MechanicsError, match="cannot emit"):
        tr(sp.atan(a))
    with pytest.raises(MechanicsError, match="no CasADi counterpart"):
        tr(sp.Symbol("z"))
