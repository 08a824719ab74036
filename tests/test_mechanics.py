"""Stages 4-5: the generated model against a hand derivation, and invariants.

The BSA equations below are written out by hand from the paper's Sec. II-B
(with SPEC §3's typo fixes), not taken from testbed's code.
"""

import casadi as ca
import networkx as nx
import numpy as np
import pytest

from conftest import CONFIGS, compiled

def flat(value):
    return ca.DM(value).full().ravel()


MODES_TAB1 = {"DEC": (), "SEA": ((1, -1),), "STG": ((1, 0),), "BRK": ((1, 0), (1, -1))}


def random_point(model, rng, scale=1.0):
    p = model.p0() * rng.uniform(0.5, 2.0, model.n_params)
    x = rng.normal(0.0, scale, model.nx)
    u = rng.normal(0.0, 1.0)
    return x, u, p


def bsa_by_hand(x, u, P, mode):
    """Hand-derived BSA model: returns (xdot, lambda, x_plus)."""
    theta, psi, q, dpsi, dq = x
    Js = P["S.S_o"] + P["S.T_i"] + P["S.T_o"] + P["B.B"] + P["C.C_i"]
    Jl = P["L.L"]
    eps = P["model.eps"]
    tau_psi = P["S.K"] * (theta - psi) - P["S.tau_C"] * np.tanh(dpsi / eps) - P["S.d"] * dpsi
    tau_q = -P["L.L_m"] * P["model.g"] * P["L.L_cm"] * np.sin(q) - P["L.tau_C"] * np.tanh(dq / eps) - P["L.d"] * dq
    if mode == "DEC":
        acc, lam, vplus = [tau_psi / Js, tau_q / Jl], [], [dpsi, dq]
    elif mode == "SEA":  # psi_dot = q_dot: one body J_s + J_l; torque +lam on psi, -lam on q
        a = (tau_psi + tau_q) / (Js + Jl)
        lam = [Js * a - tau_psi]
        v = (Js * dpsi + Jl * dq) / (Js + Jl)
        acc, vplus = [a, a], [v, v]
    elif mode == "STG":  # psi held by the brake
        acc, lam, vplus = [0.0, tau_q / Jl], [-tau_psi], [0.0, dq]
    elif mode == "BRK":  # both held: lam1 + lam2 = -tau_psi, -lam2 = -tau_q
        acc, lam, vplus = [0.0, 0.0], [-tau_psi - tau_q, tau_q], [0.0, 0.0]
    return np.array([u, dpsi, dq, *acc]), np.array(lam), np.array([theta, psi, q, *vplus])


def test_bsa_modes_are_tab1(bsa):
    assert bsa.mode_names == ["DEC", "SEA", "STG", "BRK"]
    assert {m.name: m.constraint_matrix for m in bsa.modes} == MODES_TAB1
    assert bsa.state_names == ["theta", "psi", "q", "psi_dot", "q_dot"]
    assert {"f_BRK", "lambda_SEA", "g_STG", "outputs"} <= set(bsa.functions)


@pytest.mark.parametrize("params", ["paper", "calibrated"])
@pytest.mark.parametrize("mode", list(MODES_TAB1))
def test_bsa_equals_hand_derivation(mode, params):
    model = compiled("M-S-B-C-L", params).model
    rng = np.random.default_rng(1234)
    for _ in range(20):
        x, u, p = random_point(model, rng)
        P = dict(zip(model.param_names, p))
        xdot, lam, xplus = bsa_by_hand(x, u, P, mode)
        np.testing.assert_allclose(flat(model.f(mode)(x, u, p)), xdot, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(flat(model.lam(mode)(x, u, p)), lam, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(flat(model.g(mode)(x, p)), xplus, rtol=1e-10, atol=1e-10)


def test_sea_equals_hand_derivation():
    model = compiled("M-S-L\nL: Link(a = rigid)").model
    assert model.state_names == ["theta", "q", "q_dot"]
    rng = np.random.default_rng(7)
    for _ in range(20):
        x, u, p = random_point(model, rng)
        P = dict(zip(model.param_names, p))
        theta, q, dq = x
        J = P["S.S_o"] + P["S.T_i"] + P["S.T_o"] + P["L.L"]
        fr = P["S.tau_C"] * np.tanh(dq / P["model.eps"]) + P["S.d"] * dq + P["L.tau_C"] * np.tanh(dq / P["model.eps"]) + P["L.d"] * dq
        ddq = (P["S.K"] * (theta - q) - P["L.L_m"] * P["model.g"] * P["L.L_cm"] * np.sin(q) - fr) / J
        np.testing.assert_allclose(flat(model.f("SEA")(x, u, p)), [u, dq, ddq], rtol=1e-10, atol=1e-10)


def test_torque_source_clutched_sea_by_hand():
    model = compiled((CONFIGS / "clutched_sea.tb").read_text()).model
    assert model.motor_source == "torque" and model.mode_names == ["DEC", "SEA"]
    assert model.state_names == ["theta", "chi", "q", "theta_dot", "chi_dot", "q_dot"]
    rng = np.random.default_rng(3)
    for _ in range(10):
        x, tau_m, p = random_point(model, rng)
        P = dict(zip(model.param_names, p))
        th, chi, q, dth, dchi, dq = x
        Jm, Jr = P["M.M"] * P["M.gear"] ** 2 + P["C.C_i"], P["S.S_i"]  # rotor-side M seen at the output
        Jl = P["S.S_o"] + P["S.T_i"] + P["S.T_o"] + P["L.L"]
        ts = P["S.K"] * (chi - q)
        e = P["model.eps"]
        tq = ts - P["L.L_m"] * P["model.g"] * P["L.L_cm"] * np.sin(q) - (P["S.tau_C"] + P["L.tau_C"]) * np.tanh(dq / e) - (P["S.d"] + P["L.d"]) * dq
        # DEC: motor and spring input are separate
        np.testing.assert_allclose(flat(model.f("DEC")(x, tau_m, p)), [dth, dchi, dq, tau_m / Jm, -ts / Jr, tq / Jl], rtol=1e-10, atol=1e-10)
        # SEA: motor + spring input move together
        a = (tau_m - ts) / (Jm + Jr)
        np.testing.assert_allclose(flat(model.f("SEA")(x, tau_m, p)), [dth, dchi, dq, a, a, tq / Jl], rtol=1e-10, atol=1e-10)
        v = (Jm * dth + Jr * dchi) / (Jm + Jr)
        np.testing.assert_allclose(flat(model.g("SEA")(x, p)), [th, chi, q, v, v, dq], rtol=1e-10, atol=1e-10)


INVARIANT_CHAINS = [
    "M-S-B-C-L",
    "M-S-L\nL: Link(a = rigid)",
    "M-B-S-C-L",
    "M-S-B-C-S-L\nS2: Spring(input = b)\nL: Link(a = rigid)",
    "M-C-S-L\nM: Motor(source = torque)\nS: Spring(input = b)\nL: Link(a = rigid)",
    "M-C-S-B-L\nM: Motor(source = torque)\nS: Spring(input = b)\nL: Link(a = rigid)",
    "M-S-B-C-S-B-C-L\nS2: Spring(input = b)",
]


def _dynamic_velocity_indices(model):
    coords = model.options["dynamic_coordinates"]
    return [model.state_names.index(f"{c}_dot") for c in coords]


def _groups(model, mode):
    """Bodies joined by the mode's engaged clutches, and which groups touch the frame."""
    names = [b.name for b in model.bodies]
    g = nx.Graph()
    g.add_nodes_from(names + ["frame"])
    for sw in model.switches:
        if sw.name in mode.engaged:
            g.add_edge(sw.bodies[0], "frame" if sw.kind == "brake" else sw.bodies[1])
    return [c for c in nx.connected_components(g) if "frame" not in c and len(c) > 1]


@pytest.mark.parametrize("text", INVARIANT_CHAINS)
def test_impact_maps_satisfy_constraints_and_conserve_momentum(text):
    model = compiled(text).model
    rng = np.random.default_rng(11)
    vidx = _dynamic_velocity_indices(model)
    coords = model.options["dynamic_coordinates"]
    inertia = {b.coordinate: b.inertia for b in model.bodies}
    p = model.p0()
    for mode in model.modes:
        for _ in range(5):
            x = rng.normal(0, 1, model.nx)
            xp = flat(model.g(mode.name)(x, p))
            np.testing.assert_allclose(xp[: len(coords) + (model.motor_source == "velocity")], x[: len(coords) + (model.motor_source == "velocity")])
            C = np.array(mode.constraint_matrix, dtype=float).reshape(-1, len(coords))
            assert np.allclose(C @ xp[vidx], 0.0, atol=1e-12)
            by_name = {b.name: b.coordinate for b in model.bodies}
            for group in _groups(model, mode):
                members = [by_name[n] for n in group if by_name[n] in coords]
                before = sum(inertia[c] * x[model.state_names.index(f"{c}_dot")] for c in members)
                after = sum(inertia[c] * xp[model.state_names.index(f"{c}_dot")] for c in members)
                assert after == pytest.approx(before, rel=1e-10, abs=1e-12)
            # bodies not touched by any engaged switch keep their velocity
            touched = {n for sw in model.switches if sw.name in mode.engaged for n in sw.bodies}
            for b in model.bodies:
                if b.name not in touched and b.coordinate in coords:
                    i = model.state_names.index(f"{b.coordinate}_dot")
                    assert xp[i] == x[i]


@pytest.mark.parametrize("text", INVARIANT_CHAINS)
def test_power_balance_without_friction_and_gravity(text):
    """d/dt (E_kin + E_spring) = spring torque x motor velocity (or tau_m x theta_dot)."""
    model = compiled(text).model
    zero = {n: 0.0 for n in model.param_names if n.endswith((".tau_C", ".d", ".L_m"))}
    p = model.p0(**zero)
    xs, us = ca.SX.sym("x", model.nx), ca.SX.sym("u")
    out = model.functions["outputs"](x=xs, u=us, p=p)
    energy = ca.Function("E", [xs, us], [ca.jacobian(out["E_kin"] + out["E_pot"], xs)])
    motor_springs = [k for k, s in enumerate(model.springs) if s.input_body == "m"]
    rng = np.random.default_rng(5)
    for mode in model.modes:
        for _ in range(5):
            x = flat(model.g(mode.name)(rng.normal(0, 1, model.nx), p))  # a state on the mode's constraints
            u = 0.0 if mode.motor_locked else rng.normal()
            xdot = flat(model.f(mode.name)(x, u, p))
            dE = float(flat(energy(x, u)) @ xdot)
            if model.motor_source == "velocity":
                tau_s = flat(model.functions["outputs"](x, u, p)[1])
                power = sum(tau_s[k] for k in motor_springs) * u
            else:
                power = u * x[model.state_names.index("theta_dot")]
            assert dE == pytest.approx(power, rel=1e-8, abs=1e-9)


def test_redundant_rows_are_reduced():
    model = compiled("M-S-B-B-C-L").model
    both = next(m for m in model.modes if set(m.engaged) == {"B1", "B2"})
    assert both.constraint_matrix == ((1, 0),)
    assert both.dropped_rows and "B2" in both.dropped_rows[0]
    allm = next(m for m in model.modes if set(m.engaged) == {"B1", "B2", "C"})
    assert allm.constraint_matrix == ((1, 0), (1, -1))


def test_brake_on_velocity_source_motor_holds_the_motor():
    model = compiled("M-B-S-C-L").model
    held = [m for m in model.modes if "B" in m.engaged]
    assert held and all(m.motor_locked for m in held)
    x = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    assert float(model.f(held[0].name)(x, 0.7, model.p0())[0]) == 0.0


def test_hysteresis_adds_bouc_wen_state():
    model = compiled("M-S-B-C-L", hysteresis=True).model
    assert model.state_names[-1] == "h_S"
    rng = np.random.default_rng(2)
    x, u, p = random_point(model, rng)
    P = dict(zip(model.param_names, p))
    theta, psi, q, dpsi, dq, h = x
    dphi = u - dpsi
    hdot = P["S.alpha"] * dphi - P["S.beta"] * abs(dphi) * h - P["S.gamma"] * dphi * abs(h)
    xdot = flat(model.f("DEC")(x, u, p))
    assert xdot[-1] == pytest.approx(hdot, rel=1e-12)
    Js = P["S.S_o"] + P["S.T_i"] + P["S.T_o"] + P["B.B"] + P["C.C_i"]
    tau_psi = P["S.K"] * (theta - psi - h) - P["S.tau_C"] * np.tanh(dpsi / P["model.eps"]) - P["S.d"] * dpsi
    assert xdot[3] == pytest.approx(tau_psi / Js, rel=1e-10)


def test_latex_has_every_mode():
    tex = compiled("M-S-B-C-L").mechanics.latex()
    for name in MODES_TAB1:
        assert rf"C_{{\mathrm{{{name}}}}}" in tex
    assert r"\tanh" in tex and r"\sin" in tex


@pytest.mark.parametrize("text", INVARIANT_CHAINS)
def test_energy_balance_with_friction_and_gravity(text):
    """d/dt (E_kin + E_pot) = P_motor - P_friction along every f_p, on the mode's constraints."""
    model = compiled(text).model
    p = model.p0()
    xs, us = ca.SX.sym("x", model.nx), ca.SX.sym("u")
    out = model.functions["outputs"](x=xs, u=us, p=p)
    grad = ca.Function("dE", [xs, us], [ca.jacobian(out["E_kin"] + out["E_pot"], xs)])
    rng = np.random.default_rng(8)
    for mode in model.modes:
        for _ in range(5):
            x = flat(model.g(mode.name)(rng.normal(0, 0.5, model.nx), p))
            u = 0.0 if mode.motor_locked else rng.normal()
            dE = float(flat(grad(x, u)) @ flat(model.f(mode.name)(x, u, p)))
            p_motor, p_friction = (float(v) for v in model.functions["power"](x, u, p))
            assert p_friction >= 0
            assert dE == pytest.approx(p_motor - p_friction, rel=1e-8, abs=1e-9)
