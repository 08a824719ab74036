"""Stage 5: `Mechanics` -> `CasadiModel`: every mode's f, lambda and g as CasADi Functions.

All physical parameters are the input vector p, so a sweep over a stiffness
or an inertia needs no recompile.  sympy expressions are translated node by
node into CasADi SX with a memo, so shared subexpressions stay shared.
"""

from __future__ import annotations

import casadi as ca
import sympy as sp

from testbed.errors import MechanicsError
from testbed.compiler.mechanics import Mechanics
from testbed.model import BodyInfo, CasadiModel, ModeInfo, MotorSource, SpringInfo, SwitchInfo

_FUNCS = {
    sp.sin: ca.sin,
    sp.cos: ca.cos,
    sp.tan: ca.tan,
    sp.tanh: ca.tanh,
    sp.exp: ca.exp,
    sp.log: ca.log,
    sp.Abs: ca.fabs,
    sp.sign: ca.sign,
}


class _Translator:
    def __init__(self, env: dict[sp.Symbol, ca.SX]):
        self.memo: dict[sp.Basic, ca.SX] = dict(env)

    def __call__(self, expr: sp.Basic):
        hit = self.memo.get(expr)
        if hit is not None:
            return hit
        if expr.is_Number:
            out = ca.SX(float(expr))
        elif isinstance(expr, sp.Add):
            args = [self(a) for a in expr.args]
            out = args[0]
            for a in args[1:]:
                out = out + a
        elif isinstance(expr, sp.Mul):
            args = [self(a) for a in expr.args]
            out = args[0]
            for a in args[1:]:
                out = out * a
        elif isinstance(expr, sp.Pow):
            base, exp = expr.args
            b = self(base)
            if exp == -1:
                out = 1 / b
            elif exp.is_Integer and int(exp) == 2:
                out = b * b
            elif exp == sp.Rational(1, 2):
                out = ca.sqrt(b)
            else:
                out = b ** self(exp)
        elif expr.func in _FUNCS:
            out = _FUNCS[expr.func](self(expr.args[0]))
        elif expr.is_Symbol:
            raise MechanicsError(f"internal: symbol {expr} has no CasADi counterpart")
        else:
            raise MechanicsError(f"internal: cannot emit {expr.func.__name__} to CasADi")
        self.memo[expr] = out
        return out

    def matrix(self, m: sp.Matrix) -> ca.SX:
        if m.rows == 0:
            return ca.SX(0, 1)
        return ca.vertcat(*[self(e) for e in m])


def emit(mech: Mechanics) -> CasadiModel:
    """Build the CasADi Functions of every mode.

    >>> from testbed.compiler import compile_text
    >>> model = compile_text("M-S-B-C-L")
    >>> sorted(model.functions)[:3]
    ['f_BRK', 'f_DEC', 'f_SEA']
    """
    b = mech.bodies
    x = ca.SX.sym("x", len(mech.x))
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", len(mech.p))
    env = {s: x[i] for i, s in enumerate(mech.x)}
    env[mech.u] = u[0]
    env.update({s: p[i] for i, s in enumerate(mech.p)})
    tr = _Translator(env)

    functions: dict[str, ca.Function] = {}
    modes = []
    dyn_names = [b.bodies[k].coordinate for k in mech.dynamic]
    for mode in mech.modes:
        f = tr.matrix(mode.f)
        lam = tr.matrix(mode.lam)
        g = tr.matrix(mode.g)
        functions[f"f_{mode.name}"] = ca.Function(f"f_{mode.name}", [x, u, p], [f], ["x", "u", "p"], ["xdot"])
        functions[f"lambda_{mode.name}"] = ca.Function(f"lambda_{mode.name}", [x, u, p], [lam], ["x", "u", "p"], ["lambda"])
        functions[f"g_{mode.name}"] = ca.Function(f"g_{mode.name}", [x, p], [g], ["x", "p"], ["x_plus"])
        modes.append(
            ModeInfo(
                name=mode.name,
                engaged=mode.engaged,
                constraint_matrix=tuple(tuple(int(v) for v in mode.constraint_matrix.row(r)) for r in range(mode.constraint_matrix.rows)),
                motor_locked=mode.motor_locked,
                dropped_rows=mode.dropped_rows,
                link_held=mode.role.link_held,
                link_driven=mode.role.link_driven,
            )
        )
    functions["outputs"] = ca.Function(
        "outputs",
        [x, u, p],
        [tr.matrix(mech.phi), tr.matrix(mech.tau_s), tr(mech.kinetic), tr(mech.potential)],
        ["x", "u", "p"],
        ["phi", "tau_s", "E_kin", "E_pot"],
    )
    functions["power"] = ca.Function(
        "power", [x, u, p], [tr(mech.motor_power), tr(mech.friction_power)], ["x", "u", "p"], ["P_motor", "P_friction"]
    )

    bodies = [
        BodyInfo(body.name, body.coordinate, body.parts, body.inertia_value, body.inertia_expr) for body in b.bodies
    ]
    springs = [
        SpringInfo(s.name, b.bodies[s.input].name, b.bodies[s.output].name, s.phi_max, s.tau_max) for s in b.springs
    ]
    switches = [SwitchInfo(s.name, s.kind, tuple(b.bodies[i].name for i in s.bodies), s.delay_engage, s.delay_release)
                for s in b.switches]
    act = b.actuator
    limits = {}
    if act.angle_limit:
        limits["theta"] = act.angle_limit
    if mech.motor_source == MotorSource.VELOCITY and act.velocity_limit:
        limits["u"] = act.velocity_limit
    if mech.motor_source == MotorSource.TORQUE and act.torque_limit:
        limits["u"] = act.torque_limit
    if mech.motor_source == MotorSource.TORQUE and act.velocity_limit:
        limits["theta_dot"] = act.velocity_limit  # the motor speed limit bounds the state
    state_names = [str(s) for s in mech.x]
    link = b.bodies[b.link]
    return CasadiModel(
        name=b.path,
        source=b.path,
        motor_source=mech.motor_source,
        state_names=state_names,
        control_names=["u"] if mech.motor_source == MotorSource.VELOCITY else ["tau_m"],
        parameters=list(b.parameters),
        bodies=bodies,
        springs=springs,
        switches=switches,
        modes=modes,
        functions=functions,
        limits=limits,
        link_velocity_index=state_names.index(f"{link.coordinate}_dot"),
        link_angle_index=state_names.index(link.coordinate),
        options={
            "parameter_set": b.parameter_set,
            "hysteresis": mech.hysteresis,
            "dynamic_coordinates": dyn_names,
            "control": "u = theta_dot" if mech.motor_source == MotorSource.VELOCITY else "u = tau_m",
        },
    )
