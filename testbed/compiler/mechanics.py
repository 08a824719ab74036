"""Stage 4: `Bodies` -> `Mechanics` (sympy): modes, C_p, EOM, lambda_p, f_p, g_p.

Model (SPEC §3, the paper's Sec. II-B with its typos fixed):

    B xi'' + g(xi) + tau_f = tau_s + C_p^T lambda
    lambda_p = -(C B^-1 C^T)^-1 C B^-1 tau,          tau = tau_s - g - tau_f
    f_p = [u, xi', B^-1 (tau + C^T lambda)]
    entering p:  xi'+ = xi'- + B^-1 C^T Lambda,   Lambda = -(C B^-1 C^T)^-1 C xi'-

Everything is matrices and linear solves; no ``simplify`` on the hot path.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import sympy as sp

from testbed.errors import Diagnostics, MechanicsError, UnknownModeError, suggest
from testbed.compiler.lump import Bodies
from testbed.model import MotorSource, SwitchKind


@dataclass(frozen=True)
class Mode:
    name: str
    engaged: tuple[str, ...]
    constraint_matrix: sp.Matrix  # reduced C_p over the dynamic coordinates
    rows: tuple[str, ...]  # which switch each kept row comes from
    dropped_rows: tuple[str, ...]
    motor_locked: bool
    lam: sp.Matrix  # constraint torques, one per kept row
    f: sp.Matrix  # xdot
    g: sp.Matrix  # reset map on entering the mode
    role: "ModeRole"


@dataclass(frozen=True)
class Mechanics:
    bodies: Bodies
    motor_source: MotorSource
    hysteresis: bool
    x: tuple[sp.Symbol, ...]
    u: sp.Symbol
    p: tuple[sp.Symbol, ...]
    dynamic: tuple[int, ...]  # body indices with dynamics (velocity source: all but the motor)
    mass_matrix: sp.Matrix  # B over the dynamic bodies
    applied: sp.Matrix  # tau = tau_s - g - tau_f (+ tau_m) over the dynamic bodies
    modes: tuple[Mode, ...]
    phi: sp.Matrix  # spring deflections
    tau_s: sp.Matrix  # spring torques
    kinetic: sp.Expr
    potential: sp.Expr
    motor_power: sp.Expr  # power the motor puts into the bodies
    friction_power: sp.Expr  # power lost to friction (>= 0)

    @property
    def state_names(self) -> list[str]:
        return [str(s) for s in self.x]

    def mode(self, name: str) -> Mode:
        """The mode called `name`.

        >>> from testbed.compiler import build_bodies
        >>> derive(build_bodies("M-S-B-C-L")).mode("STG").engaged
        ('B',)
        >>> derive(build_bodies("M-S-B-C-L")).mode("SAE")
        Traceback (most recent call last):
        testbed.errors.UnknownModeError: no mode named 'SAE' (did you mean 'SEA'?); valid modes: DEC, SEA, STG, BRK
        """
        for m in self.modes:
            if m.name == name:
                return m
        names = [m.name for m in self.modes]
        raise UnknownModeError(f"no mode named {name!r}{suggest(name, names)}; valid modes: {', '.join(names)}")

    def latex(self) -> str:
        """The model as LaTeX: B, tau, and per mode C_p, lambda_p, f_p, g_p."""
        names = {s: _latex_name(str(s)) for s in self.p}
        names.update({s: _latex_state(str(s)) for s in self.x})
        names[self.u] = "u" if self.motor_source == MotorSource.VELOCITY else r"\tau_m"

        def tex(m) -> str:
            return sp.latex(m, symbol_names=names)

        def shown(m) -> sp.Matrix:  # entries that are identically zero (e.g. a held body's acceleration) as 0
            return m.applyfunc(lambda e: sp.Integer(0) if _is_zero(e) else e)

        out = [
            "% testbed model of " + self.bodies.path,
            r"\begin{align*}",
            r"x &= " + tex(sp.Matrix(self.x)) + r", \quad u = " + (r"\dot{\theta}" if self.motor_source == MotorSource.VELOCITY
                                                                   else names[self.u]) + r"\\",
            r"B &= " + tex(self.mass_matrix) + r"\\",
            r"\tau &= " + tex(self.applied),
            r"\end{align*}",
        ]
        for m in self.modes:
            out += [
                f"% mode {m.name}: engaged {', '.join(m.engaged) or 'none'}",
                r"\begin{align*}",
                rf"C_{{\mathrm{{{m.name}}}}} &= " + (tex(m.constraint_matrix) if m.constraint_matrix.rows else r"-") + r"\\",
                rf"\lambda_{{\mathrm{{{m.name}}}}} &= " + (tex(shown(m.lam)) if m.lam.rows else r"-") + r"\\",
                rf"f_{{\mathrm{{{m.name}}}}} &= " + tex(shown(m.f)) + r"\\",
                rf"g_{{\mathrm{{{m.name}}}}} &= " + tex(shown(m.g)),
                r"\end{align*}",
            ]
        return "\n".join(out) + "\n"


def _is_zero(expr) -> bool:
    """Whether `expr` is identically zero: near zero at random points, then confirmed by sympy."""
    if expr == 0 or not expr.free_symbols:
        return expr == 0
    import random

    rng = random.Random(0)
    symbols = sorted(expr.free_symbols, key=str)
    for _ in range(3):
        value = complex(expr.xreplace({x: sp.Float(rng.uniform(0.5, 1.5)) for x in symbols}).evalf())
        if abs(value) > 1e-9:
            return False
    return sp.simplify(sp.cancel(sp.together(expr))) == 0


def _latex_name(name: str) -> str:
    inst, _, param = name.partition(".")
    base = {"tau_C": r"\tau_{C}", "phi_max": r"\phi_{max}", "tau_max": r"\tau_{max}", "theta_max": r"\theta_{max}",
            "u_max": "u_{max}", "alpha": r"\alpha", "beta": r"\beta", "gamma": r"\gamma", "eps": r"\varepsilon"}.get(param, param)
    if "_" in base and "{" not in base and "\\" not in base:  # L_cm -> L_{\mathrm{cm}}, S_o -> S_{o}
        head, sub = base.split("_", 1)
        base = rf"{head}_{{{sub}}}" if len(sub) == 1 else rf"{head}_{{\mathrm{{{sub.replace('_', ' ')}}}}}"
    if inst == "model":
        return base
    return rf"{base}^{{{inst}}}" if "_" in base or "^" in base else rf"{base}_{{{inst}}}"


def _latex_state(name: str) -> str:
    dot = name.endswith("_dot")
    base = name[:-4] if dot else name
    core = base.rstrip("0123456789")
    idx = base[len(core):]
    sym = {"theta": r"\theta", "psi": r"\psi", "chi": r"\chi", "q": "q"}.get(core, core)
    if core.startswith("h_"):
        sym = "h_{" + core[2:] + "}"
    sym = sym + (f"_{{{idx}}}" if idx else "")
    return rf"\dot{{{sym}}}" if dot else sym


@dataclass(frozen=True)
class _Symbols:
    """The symbols of one derivation: parameters, coordinates, velocities, control, hysteresis states."""

    source: MotorSource
    psym: dict[str, sp.Symbol]  # parameter name -> symbol
    pos: list[sp.Symbol]  # one coordinate per body
    vel: list[sp.Symbol]
    u: sp.Symbol
    h: list[sp.Symbol]  # one hysteresis state per spring (empty without hysteresis)
    dynamic: tuple[int, ...]  # body indices with dynamics (velocity source: all but the motor)
    x: list[sp.Symbol]  # the state vector
    v_all: list[sp.Expr]  # velocity of every body (the velocity-source motor's is u)


@dataclass(frozen=True)
class _Forces:
    """Spring deflections and torques, the applied torque on every body, and the power terms."""

    phi: sp.Matrix
    tau_s: sp.Matrix
    torque: list[sp.Expr]  # over all bodies
    motor_power: sp.Expr
    friction_power: sp.Expr


def derive(bodies: Bodies, hysteresis: bool = False) -> Mechanics:
    """Derive every mode's equations of motion, constraint torques and impact map.

    >>> from testbed.compiler import build_bodies
    >>> mech = derive(build_bodies("M-S-B-C-L"))
    >>> [m.name for m in mech.modes]
    ['DEC', 'SEA', 'STG', 'BRK']
    """
    sym = _symbols(bodies, hysteresis)
    forces = _forces(bodies, sym)
    dynamic = sym.dynamic
    inertia = [sp.Add(*[sym.psym[part] * sym.psym[dict(b.reflected)[part]] ** 2 if part in dict(b.reflected)
                        else sym.psym[part] for part in b.parts]) for b in bodies.bodies]
    B = sp.diag(*[inertia[k] for k in dynamic])
    tau = sp.Matrix([forces.torque[k] for k in dynamic])
    hdot = _hysteresis_rates(bodies, sym) if hysteresis else []

    rows = _switch_rows(bodies, sym.source)
    roles = mode_roles(bodies)
    names = _mode_names(bodies, roles)
    Binv = sp.diag(*[1 / inertia[k] for k in dynamic])
    modes = tuple(
        _mode(engaged, names[frozenset(engaged)], roles[frozenset(engaged)], rows, sym, Binv, tau, hdot)
        for engaged in switch_combinations(bodies)
    )
    kinetic, potential = _energies(bodies, sym, inertia, forces.phi)
    return Mechanics(
        bodies=bodies,
        motor_source=sym.source,
        hysteresis=hysteresis,
        x=tuple(sym.x),
        u=sym.u,
        p=tuple(sym.psym[p.name] for p in bodies.parameters),
        dynamic=dynamic,
        mass_matrix=B,
        applied=tau,
        modes=modes,
        phi=forces.phi,
        tau_s=forces.tau_s,
        kinetic=kinetic,
        potential=potential,
        motor_power=forces.motor_power,
        friction_power=forces.friction_power,
    )


# --- symbols and the state vector -------------------------------------------------

def _symbols(bodies: Bodies, hysteresis: bool) -> _Symbols:
    """x = [θ, ξ..., ξ'...] for the velocity source, [θ, ξ..., θ', ξ'...] for the torque source, then h."""
    source = bodies.actuator.source
    psym = {p.name: sp.Symbol(p.name, real=True) for p in bodies.parameters}
    n = len(bodies.bodies)
    pos = [sp.Symbol(b.coordinate, real=True) for b in bodies.bodies]
    vel = [sp.Symbol(f"{b.coordinate}_dot", real=True) for b in bodies.bodies]
    u = sp.Symbol("u", real=True)
    h = [sp.Symbol(f"h_{s.name}", real=True) for s in bodies.springs] if hysteresis else []
    if hysteresis:
        missing = [s.name for s in bodies.springs if s.hysteresis is None]
        if missing:
            raise MechanicsError(f"hysteresis requested, but spring(s) {', '.join(missing)} have no Bouc-Wen factors in the library")
    if source == MotorSource.VELOCITY:
        dynamic = tuple(range(1, n))
        x = [pos[0]] + pos[1:] + vel[1:] + h
    else:
        dynamic = tuple(range(n))
        x = pos + vel + h
    v_all = [u if (source == MotorSource.VELOCITY and k == 0) else vel[k] for k in range(n)]
    return _Symbols(source, psym, pos, vel, u, h, dynamic, x, v_all)


# --- spring torques, gravity, friction --------------------------------------------

def _forces(bodies: Bodies, sym: _Symbols) -> _Forces:
    """tau = tau_s - g - tau_f (+ tau_m) on every body, and the motor's and friction's power."""
    psym, pos, vel, u, h, v_all, source = sym.psym, sym.pos, sym.vel, sym.u, sym.h, sym.v_all, sym.source
    n = len(bodies.bodies)
    eps, g0 = psym["model.eps"], psym["model.g"]
    phi = sp.Matrix([pos[s.input] - pos[s.output] for s in bodies.springs])
    tau_s = sp.Matrix(
        [psym[s.stiffness] * (phi[k] - (h[k] if h else 0)) for k, s in enumerate(bodies.springs)]
    )
    torque = [sp.Integer(0)] * n
    for k, s in enumerate(bodies.springs):
        torque[s.output] += tau_s[k]
        torque[s.input] -= tau_s[k]
    friction_power = sp.Integer(0)
    for b in bodies.bodies:
        for mass, com in b.gravities:
            torque[b.index] -= psym[mass] * g0 * psym[com] * sp.sin(pos[b.index])
        for coulomb, viscous in b.frictions:
            loss = (psym[coulomb] * sp.tanh(v_all[b.index] / eps) if coulomb else 0) \
                + (psym[viscous] * v_all[b.index] if viscous else 0)
            torque[b.index] -= loss
            if source == MotorSource.TORQUE or b.index != 0:
                friction_power += loss * v_all[b.index]
    for d in bodies.dampers:  # c (v_in - v_out) on the output, the reaction on the input
        slip = v_all[d.input] - v_all[d.output]
        torque[d.output] += psym[d.damping] * slip
        torque[d.input] -= psym[d.damping] * slip
        friction_power += psym[d.damping] * slip ** 2  # dissipated
    if source == MotorSource.VELOCITY:  # the motor holds its velocity against the springs (and dampers) on its body
        spring_on_motor = sum((tau_s[k] * (1 if s.input == 0 else 0) - tau_s[k] * (1 if s.output == 0 else 0)
                               for k, s in enumerate(bodies.springs)), sp.Integer(0))
        spring_on_motor += sum((psym[d.damping] * (v_all[d.input] - v_all[d.output]) * ((d.input == 0) - (d.output == 0))
                                for d in bodies.dampers), sp.Integer(0))
        motor_power = spring_on_motor * u
    else:
        motor_power = u * vel[0]
        torque[0] += u
    return _Forces(phi, tau_s, torque, motor_power, friction_power)


def _hysteresis_rates(bodies: Bodies, sym: _Symbols) -> list[sp.Expr]:
    """Bouc-Wen: h' = alpha phi' - beta |phi'| h - gamma phi' |h| per spring.

    A held velocity-source motor is handled by substituting u = 0 in the mode.
    """
    out = []
    for k, s in enumerate(bodies.springs):
        a, b_, c = (sym.psym[q] for q in s.hysteresis)
        dphi = sym.v_all[s.input] - sym.v_all[s.output]
        out.append(a * dphi - b_ * sp.Abs(dphi) * sym.h[k] - c * dphi * sp.Abs(sym.h[k]))
    return out


# --- switches as rows over all bodies ---------------------------------------------

def _switch_rows(bodies: Bodies, source: MotorSource) -> dict[str, list[int]]:
    """Each switch's constraint row over all bodies: a brake holds its body, a clutch equates two.

    Every clutch that the velocity-source motor cannot express is reported (sorted by position).
    """
    diags = Diagnostics(bodies.source)
    rows = {}
    for sw in bodies.switches:
        row = [0] * len(bodies.bodies)
        if sw.kind == SwitchKind.BRAKE:
            row[sw.bodies[0]] = 1
        else:
            row[sw.bodies[0]], row[sw.bodies[1]] = 1, -1
        if source == MotorSource.VELOCITY and sw.kind == SwitchKind.CLUTCH and 0 in sw.bodies:
            other = bodies.bodies[sw.bodies[1] if sw.bodies[0] == 0 else sw.bodies[0]]
            diags.add(
                MechanicsError,
                f"clutch {sw.name} couples body J_{other.name} ({other.inertia_expr}) to the motor body; the "
                f"velocity-source motor cannot express this (the coupled body's acceleration would be du/dt). "
                f"Use the torque-source motor: `{bodies.actuator.instance}: Motor(source = torque)`",
                bodies.positions.get(sw.name) if bodies.positions else None,
            )
        rows[sw.name] = row
    diags.check()
    return rows


def switch_combinations(bodies: Bodies) -> list[tuple[str, ...]]:
    """Every set of engaged switches, in binary order over the chain's switches (none engaged first).

    >>> from testbed.compiler import build_bodies
    >>> switch_combinations(build_bodies("M-S-B-C-L"))
    [(), ('C',), ('B',), ('B', 'C')]
    """
    nsw = len(bodies.switches)
    return [
        tuple(bodies.switches[k].name for k in range(nsw) if combo >> (nsw - 1 - k) & 1) for combo in range(2**nsw)
    ]


# --- one mode ----------------------------------------------------------------------

def _mode(engaged: tuple[str, ...], name: str, role: "ModeRole", switch_rows: dict[str, list[int]],
          sym: _Symbols, Binv: sp.Matrix, tau: sp.Matrix, hdot: list[sp.Expr]) -> Mode:
    """C_p (independent rows only), lambda_p, f_p and the impact map g_p of one switch combination."""
    source, dynamic, pos, vel, u = sym.source, sym.dynamic, sym.pos, sym.vel, sym.u
    locked = False
    kept_rows, kept_names, dropped = [], [], []
    for sw_name, row in switch_rows.items():
        if sw_name not in engaged:
            continue
        if source == MotorSource.VELOCITY and row[0] != 0:
            locked = True  # a brake on the motor body: the motor is held, u = 0
            continue
        cand = [row[k] for k in dynamic]
        trial = sp.Matrix(kept_rows + [cand])
        if trial.rank() > len(kept_rows):
            kept_rows.append(cand)
            kept_names.append(sw_name)
        else:
            dropped.append(f"{sw_name}: {cand} (implied by {', '.join(kept_names)})")
    v_dyn = sp.Matrix([vel[k] for k in dynamic])
    C = sp.Matrix(kept_rows) if kept_rows else sp.zeros(0, len(dynamic))
    if C.rows:
        A = C * Binv * C.T
        lam = A.LUsolve(-C * Binv * tau)
        acc = Binv * (tau + C.T * lam)
        Lam = A.LUsolve(-C * v_dyn)
        v_plus = v_dyn + Binv * C.T * Lam
    else:
        lam = sp.zeros(0, 1)
        acc = Binv * tau
        v_plus = v_dyn
    if source == MotorSource.VELOCITY:
        theta_rate = sp.Integer(0) if locked else u
        f = [theta_rate] + [vel[k] for k in dynamic] + list(acc)
        g = [pos[0]] + [pos[k] for k in dynamic] + list(v_plus)
    else:
        f = [vel[k] for k in range(len(pos))] + list(acc)
        g = list(pos) + list(v_plus)
    if hdot:
        f += hdot
        g += list(sym.h)
    if locked:
        f = [e.subs(u, 0) for e in f]
    return Mode(
        name=name,
        engaged=engaged,
        constraint_matrix=C,
        rows=tuple(kept_names),
        dropped_rows=tuple(dropped),
        motor_locked=locked,
        lam=sp.Matrix(lam),
        f=sp.Matrix(f),
        g=sp.Matrix(g),
        role=role,
    )


def _energies(bodies: Bodies, sym: _Symbols, inertia: list[sp.Expr], phi: sp.Matrix) -> tuple[sp.Expr, sp.Expr]:
    """Kinetic energy of the dynamic bodies; potential energy of the springs and of gravity."""
    psym, pos, vel = sym.psym, sym.pos, sym.vel
    kinetic = sp.Rational(1, 2) * sum((inertia[k] * vel[k] ** 2 for k in sym.dynamic), sp.Integer(0))
    potential = sum((sp.Rational(1, 2) * psym[s.stiffness] * phi[k] ** 2 for k, s in enumerate(bodies.springs)), sp.Integer(0))
    for b in bodies.bodies:
        for mass, com in b.gravities:
            potential += psym[mass] * sym.psym["model.g"] * psym[com] * (1 - sp.cos(pos[b.index]))
    return kinetic, potential


@dataclass(frozen=True)
class ModeRole:
    """What a mode does to the link: held by the frame, reached by the motor, spring held."""

    link_held: bool
    link_driven: bool
    spring_held: bool


def mode_roles(bodies: Bodies) -> dict[frozenset, ModeRole]:
    """The role of every switch combination (used for names and for pruning sequences)."""
    link = bodies.link
    roles = {}
    for engaged in map(frozenset, switch_combinations(bodies)):
        rigid = nx.Graph()
        rigid.add_nodes_from(list(range(len(bodies.bodies))) + ["frame"])
        for sw in bodies.switches:
            if sw.name in engaged:
                rigid.add_edge(sw.bodies[0], "frame" if sw.kind == SwitchKind.BRAKE else sw.bodies[1])
        held = nx.node_connected_component(rigid, "frame")
        elastic = rigid.copy()
        elastic.remove_nodes_from(["frame"] + [k for k in held if k not in ("frame", 0)])
        for s in tuple(bodies.springs) + tuple(bodies.dampers):
            if s.input in elastic and s.output in elastic:
                elastic.add_edge(s.input, s.output)
        spring_held = any((s.input in held) != (s.output in held) for s in bodies.springs)
        driven = 0 not in held and link not in held and nx.has_path(elastic, 0, link)
        roles[engaged] = ModeRole(link in held, driven, spring_held)
    return roles


def _mode_names(bodies: Bodies, roles: dict[frozenset, ModeRole]) -> dict[frozenset, str]:
    """Default mode names: the paper's (Tab. I) where the role of the mode is clear.

    BRK: the link is held to the frame; SEA: the motor drives the link; STG: the
    link is decoupled while a spring is held, so the motor can load it; DEC:
    the link is decoupled and nothing is held.  Names a .tb file gives win;
    where two modes would share a name, both get the names of their switches.
    """
    combos = list(roles)
    guess = {}
    for engaged, role in roles.items():
        if role.link_held:
            guess[engaged] = "BRK" if role.spring_held else "LCK"
        elif role.link_driven:
            guess[engaged] = "SEA"
        elif role.spring_held:
            guess[engaged] = "STG"
        else:
            guess[engaged] = "DEC"
    result = {}
    user = bodies.mode_names or {}
    used_by_user = set(user.values())
    counts: dict[str, int] = {}
    for engaged in combos:
        if engaged not in user:
            counts[guess[engaged]] = counts.get(guess[engaged], 0) + 1
    for engaged in combos:
        if engaged in user:
            result[engaged] = user[engaged]
        elif counts[guess[engaged]] == 1 and guess[engaged] not in used_by_user:
            result[engaged] = guess[engaged]
        else:
            order = [s.name for s in bodies.switches if s.name in engaged]
            result[engaged] = "_".join(order) if order else "FREE"
    if len(set(result.values())) != len(result):  # a user name equal to a switch-derived name
        dup = sorted({v for v in result.values() if list(result.values()).count(v) > 1})
        positions = bodies.mode_positions or {}
        diags = Diagnostics(bodies.source)
        for name in dup:
            theirs = [e for e, n in result.items() if n == name and e not in user]
            engaged = " + ".join(s.name for s in bodies.switches if s.name in theirs[0]) if theirs else ""
            diags.add(MechanicsError,
                      f"mode name {name} is taken: it is also testbed's name for the mode that engages "
                      f"{engaged or 'no switch'} (named after its switches); give this mode another name, or name "
                      f"that one too (`mode X = {engaged or 'none'}`)", positions.get(name))
        diags.check()
    return result
