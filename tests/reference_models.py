"""Hand-built reference models (BSA M-S-B-C-L and SEA M-S-L) with the exact
`testbed.model.CasadiModel` interface, derived by hand from SPEC.md §3.

They are the independent check for the compiler's output and the models the
optimizer tests run against.  Nothing here imports the compiler.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from testbed.model import BodyInfo, CasadiModel, ModeInfo, Parameter, SpringInfo, SwitchInfo

#: Tab. II with u_max = 1.5 rad/s (the `paper` set); `calibrated` has L.L = 0.052.
PARAMS: tuple[tuple[str, float, str], ...] = (
    ("M.M", 3.7e-7, "kg*m^2"),
    ("S.S_i", 5.3e-4, "kg*m^2"),
    ("S.S_o", 5.8e-3, "kg*m^2"),
    ("S.T_i", 6.4e-4, "kg*m^2"),
    ("S.T_o", 1.4e-4, "kg*m^2"),
    ("B.B", 7.0e-4, "kg*m^2"),
    ("C.C_i", 1.0e-3, "kg*m^2"),
    ("L.L", 0.52, "kg*m^2"),
    ("L.L_m", 1.2, "kg"),
    ("L.L_cm", 0.2, "m"),
    ("L.tau_C", 0.28, "N*m"),
    ("L.d", 0.08, "N*m*s/rad"),
    ("S.tau_C", 0.11, "N*m"),
    ("S.d", 0.04, "N*m*s/rad"),
    ("S.K", 15.0, "N*m/rad"),
    ("S.phi_max", 0.3, "rad"),
    ("S.tau_max", 4.5, "N*m"),
    ("S.alpha", 0.08, "1"),
    ("S.beta", 2.0, "1/rad"),
    ("S.gamma", 0.6, "1/rad"),
    ("M.theta_max", 1.2, "rad"),
    ("M.u_max", 1.5, "rad/s"),
    ("M.tau_max", 5.0, "N*m"),
    ("B.delay_engage", 0.022, "s"),
    ("B.delay_release", 0.022, "s"),
    ("C.delay_engage", 0.023, "s"),
    ("C.delay_release", 0.023, "s"),
    ("model.g", 9.81, "m/s^2"),
    ("model.eps", 0.01, "rad/s"),
)

PARAM_SETS = {"paper": {}, "calibrated": {"L.L": 0.052}}


def _parameters(params: str, switches: bool) -> list[Parameter]:
    values = {n: v for n, v, _ in PARAMS}
    values.update(PARAM_SETS[params])
    out = []
    for name, _, unit in PARAMS:
        if not switches and name.split(".")[0] in ("B", "C"):
            continue
        out.append(Parameter(name, values[name], unit))
    return out


def _chain(
    name: str,
    params: str,
    coords: list[str],
    inertia_exprs: list[str],
    frictions: list[list[str]],
    modes: dict[str, list[list[int]]],
    engaged: dict[str, tuple[str, ...]],
    switches: list[SwitchInfo],
    body_names: list[str],
    hysteresis: bool,
) -> CasadiModel:
    """Velocity-source chain: theta -- spring -- xi[0]; the link is xi[-1]."""
    parameters = _parameters(params, bool(switches))
    pnames = [p.name for p in parameters]
    p = ca.SX.sym("p", len(parameters))
    P = {n: p[i] for i, n in enumerate(pnames)}
    n = len(coords)
    theta = ca.SX.sym("theta")
    xi = ca.SX.sym("xi", n)
    xid = ca.SX.sym("xid", n)
    h = ca.SX.sym("h") if hysteresis else None
    x = ca.vertcat(theta, xi, xid, *( [h] if hysteresis else []))
    u = ca.SX.sym("u")
    eps = P["model.eps"]
    inertias = [sum(P[t.strip()] for t in e.split("+")) for e in inertia_exprs]
    phi = theta - xi[0]
    phid = u - xid[0]
    K = P["S.K"]
    tau_s = K * (phi - h) if hysteresis else K * phi
    tau = []
    for i in range(n):
        ti = tau_s if i == 0 else 0
        for mod in frictions[i]:
            ti = ti - P[f"{mod}.tau_C"] * ca.tanh(xid[i] / eps) - P[f"{mod}.d"] * xid[i]
        tau.append(ti)
    mgl = P["L.L_m"] * P["model.g"] * P["L.L_cm"]
    tau[-1] = tau[-1] - mgl * ca.sin(xi[-1])
    tau = ca.vertcat(*tau)
    Binv = ca.diag(1.0 / ca.vertcat(*inertias))
    functions = {}
    mode_infos = []
    for mname, rows in modes.items():
        if rows:
            C = ca.DM(rows)
            S = C @ Binv @ C.T
            lam = -ca.solve(S, C @ Binv @ tau)
            xidd = Binv @ (tau + C.T @ lam)
            Lam = -ca.solve(S, C @ xid)
            xid_plus = xid + Binv @ C.T @ Lam
        else:
            lam = ca.SX(0, 1)
            xidd = Binv @ tau
            xid_plus = xid
        xdot = [u, xid, xidd]
        xplus = [theta, xi, xid_plus]
        if hysteresis:
            xdot.append(P["S.alpha"] * phid - P["S.beta"] * ca.fabs(phid) * h
                        - P["S.gamma"] * phid * ca.fabs(h))
            xplus.append(h)
        functions[f"f_{mname}"] = ca.Function(f"f_{mname}", [x, u, p], [ca.vertcat(*xdot)],
                                              ["x", "u", "p"], ["xdot"])
        functions[f"lambda_{mname}"] = ca.Function(f"lambda_{mname}", [x, u, p], [lam],
                                                   ["x", "u", "p"], ["lambda"])
        functions[f"g_{mname}"] = ca.Function(f"g_{mname}", [x, p], [ca.vertcat(*xplus)],
                                              ["x", "p"], ["x_plus"])
        mode_infos.append(ModeInfo(mname, engaged[mname], tuple(tuple(r) for r in rows)))
    jm = P["M.M"] + P["S.S_i"]
    ekin = 0.5 * jm * u**2 + 0.5 * ca.dot(ca.vertcat(*inertias) * xid, xid)
    epot = 0.5 * K * phi**2 + mgl * (1 - ca.cos(xi[-1]))
    functions["outputs"] = ca.Function("outputs", [x, u, p], [ca.vertcat(phi, tau_s, ekin, epot)],
                                       ["x", "u", "p"], ["y"])
    values = {q.name: q.value for q in parameters}
    bodies = [BodyInfo("m", "theta", ("M.M", "S.S_i"), values["M.M"] + values["S.S_i"], "M.M + S.S_i")]
    for bn, c, e in zip(body_names, coords, inertia_exprs):
        parts = tuple(t.strip() for t in e.split("+"))
        bodies.append(BodyInfo(bn, c, parts, sum(values[t] for t in parts), e))
    states = ["theta", *coords, *[c + "_dot" for c in coords]] + (["h_S"] if hysteresis else [])
    return CasadiModel(
        name=name,
        source="<reference>",
        motor_source="velocity",
        state_names=states,
        control_names=["theta_dot"],
        parameters=parameters,
        bodies=bodies,
        springs=[SpringInfo("S", "m", body_names[0], "S.phi_max", "S.tau_max")],
        switches=switches,
        modes=mode_infos,
        functions=functions,
        limits={"theta": "M.theta_max", "u": "M.u_max"},
        link_velocity_index=1 + 2 * n - 1,
        link_angle_index=n,
        options={"eps": "model.eps", "hysteresis": hysteresis, "params": params},
    )


def bsa(params: str = "calibrated", hysteresis: bool = False) -> CasadiModel:
    """Bi-Stiffness Actuator M-S-B-C-L: x = [θ, ψ, q, ψ̇, q̇], modes DEC/SEA/STG/BRK."""
    return _chain(
        "M-S-B-C-L", params, ["psi", "q"],
        ["S.S_o + S.T_i + S.T_o + B.B + C.C_i", "L.L"],
        [["S"], ["L"]],
        {"DEC": [], "SEA": [[1, -1]], "STG": [[1, 0]], "BRK": [[1, 0], [1, -1]]},
        {"DEC": (), "SEA": ("C",), "STG": ("B",), "BRK": ("B", "C")},
        [SwitchInfo("B", "brake", ("s",), "B.delay_engage", "B.delay_release"),
         SwitchInfo("C", "clutch", ("s", "l"), "C.delay_engage", "C.delay_release")],
        ["s", "l"], hysteresis,
    )


def sea(params: str = "calibrated", hysteresis: bool = False) -> CasadiModel:
    """Series elastic actuator M-S-L: x = [θ, q, q̇], single mode SEA."""
    return _chain(
        "M-S-L", params, ["q"], ["S.S_o + S.T_i + S.T_o + L.L"], [["S", "L"]],
        {"SEA": []}, {"SEA": ()}, [], ["l"], hysteresis,
    )


def frictionless(model: CasadiModel, gravity: bool = False) -> np.ndarray:
    """Parameter vector of `model` with friction (and optionally gravity) removed."""
    over = {k: 0.0 for k in model.param_names if k.endswith(".tau_C") or k.endswith(".d")}
    if not gravity:
        over["model.g"] = 0.0
    return model.p0(**over)
