"""Multi-phase optimal launch: state the problem (`OcpSpec`), transcribe it
(`build_ocp`), solve it with Ipopt (`Ocp.solve`).

Transcription: one phase per mode of the user's sequence, direct collocation
(Radau or Legendre, degree and interval count per phase), phase durations
T_p >= 0 as decision variables.  The collocation equations are written as
``sum_r C[r, j] X_r = h f(X_j, U)`` with ``h = T_p / N_p`` (multiplied, never
divided), so a phase may shrink to exactly zero duration: that is how
"SEA-only" is the BRK->SEA problem with T_BRK = 0.  At every phase boundary
the reset map ``g_<MODE>`` of the entered mode joins the phases.

Radau's last collocation point is the next interval's start, so those states
are shared variables.  Path constraints: |theta| <= theta_max as variable
bounds, one phi row per spring carrying min(phi_max, tau_max / K) when
tau_s = K phi (two identical active rows would make the KKT system singular;
with hysteresis both rows), |u| <= u_max (u = 0 in `motor_locked` modes).
The NLP (CasADi SX) is built once per (model, sequence, collocation); its
parameters are the physical parameter vector p and the objective direction.  Final time (fixed or
free), the initial state (q0) and all bounds enter as numeric bounds at solve
time, so one `Ocp` serves a whole sweep (fixed and free t_f alike).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from testbed.errors import RequestError, solver_error
from testbed.model import CasadiModel

#: Ipopt options that made single solves 10-100x faster (issue 3): the dense
#: phase-duration columns upset MUMPS' scaling.
IPOPT_DEFAULTS: dict = {
    "mumps_scaling": 0,
    "mumps_permuting_scaling": 0,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
    "max_iter": 400,
    "max_wall_time": 20.0,
    "tol": 1e-8,
    "acceptable_tol": 1e-6,
    "acceptable_iter": 10,
}

SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class Collocation:
    """Collocation settings of one phase.

    Parameters
    ----------
    scheme : {"radau", "legendre"}
    degree : int
        Polynomial degree (collocation points per interval).
    intervals : int
        Number of collocation intervals of the phase.
    """

    scheme: str = "radau"
    degree: int = 3
    intervals: int = 20

    def __post_init__(self):
        if self.scheme not in ("radau", "legendre"):
            raise RequestError(f"unknown collocation scheme {self.scheme!r}; use 'radau' or 'legendre'")
        if self.degree < 1 or self.intervals < 1:
            raise RequestError("collocation degree and intervals must be >= 1")


@dataclass(frozen=True)
class OcpSpec:
    """Declarative statement of one launch problem.

    Parameters
    ----------
    sequence : tuple of str
        Mode names, one phase each, e.g. ``("BRK", "SEA")``.
    tf : float or None
        Fixed final time [s].  Exactly one of `tf`, `tf_max` is given.
    tf_max : float or None
        Free final time in ``[tf_min, tf_max]``.
    tf_min : float
        Lower bound of a free final time.
    q0 : float
        Initial link angle [rad]; the system starts at rest.
    direction : int or None
        +1 or -1: maximize ``direction * v(t_f)``.  Default: +1 for q0 == 0,
        else the direction the link falls (``-sign(q0)``).
    body : str or None
        Body whose velocity is maximized (body name or coordinate); default the link.
    collocation : Collocation or tuple of Collocation
        One setting for all phases or one per phase.
    ipopt : mapping
        Extra Ipopt options (override `IPOPT_DEFAULTS`).

    Examples
    --------
    >>> spec = OcpSpec(("BRK", "SEA"), tf=1.0)
    >>> spec.objective_direction
    1
    """

    sequence: tuple[str, ...]
    tf: float | None = None
    tf_max: float | None = None
    tf_min: float = 0.0
    q0: float = 0.0
    direction: int | None = None
    body: str | None = None
    collocation: Collocation | tuple[Collocation, ...] = Collocation()
    ipopt: Mapping = field(default_factory=dict)
    # --- arm hook (issue 11): maximize a model Function (x, p) -> scalar at t_f instead of a
    # body's velocity, and start at rest in a given state instead of `initial_state(q0)`
    objective: str | None = None
    x0: tuple[float, ...] | None = None

    def __post_init__(self):
        object.__setattr__(self, "sequence", tuple(self.sequence))
        if not self.sequence:
            raise RequestError("the mode sequence is empty")
        if (self.tf is None) == (self.tf_max is None):
            raise RequestError("give exactly one of tf (fixed final time) and tf_max (free final time)")
        horizon = self.tf if self.tf is not None else self.tf_max
        if not (horizon > 0 and math.isfinite(horizon)):
            raise RequestError(f"the final time must be positive and finite, got {horizon!r} s")
        if self.tf_max is not None and not (0 <= self.tf_min <= self.tf_max):
            raise RequestError(f"need 0 <= tf_min <= tf_max, got {self.tf_min} and {self.tf_max}")
        if self.direction not in (None, 1, -1):
            raise RequestError(f"direction must be +1 or -1, got {self.direction!r}")
        if isinstance(self.collocation, Collocation):
            object.__setattr__(self, "collocation", (self.collocation,) * len(self.sequence))
        else:
            object.__setattr__(self, "collocation", tuple(self.collocation))
            if len(self.collocation) != len(self.sequence):
                raise RequestError("give one Collocation per phase or a single one for all")

    @property
    def objective_direction(self) -> int:
        if self.direction is not None:
            return self.direction
        return 1 if self.q0 == 0 else (-1 if self.q0 > 0 else 1)

    @property
    def horizon(self) -> float:
        """The fixed final time or the upper bound of a free one."""
        return self.tf if self.tf is not None else self.tf_max

    @property
    def structure(self) -> tuple:
        """What the transcription depends on (everything else is a bound)."""
        return (self.sequence, self.collocation, self.body, tuple(sorted(self.ipopt.items())), self.objective)


@dataclass
class PhaseTrajectory:
    """One phase of a trajectory in local time (0 ... duration).

    ``x`` holds states at times ``t``; ``u`` the piecewise-constant control on
    ``[tu[k], tu[k+1])``.
    """

    mode: str
    duration: float
    t: np.ndarray
    x: np.ndarray
    tu: np.ndarray
    u: np.ndarray

    def x_at(self, s: np.ndarray) -> np.ndarray:
        s = np.atleast_1d(s)
        if len(self.t) == 1 or self.duration <= 0:
            return np.repeat(self.x[:1], len(s), axis=0)
        return np.stack([np.interp(s, self.t, self.x[:, i]) for i in range(self.x.shape[1])], axis=1)

    def u_at(self, s: np.ndarray) -> np.ndarray:
        s = np.atleast_1d(s)
        k = np.clip(np.searchsorted(self.tu, s, side="right") - 1, 0, len(self.tu) - 1)
        return self.u[k]


def _collocation_matrices(scheme: str, d: int):
    tau = np.append(0.0, ca.collocation_points(d, scheme))
    C = np.zeros((d + 1, d + 1))  # C[r, j]: derivative of basis r at tau_j
    D = np.zeros(d + 1)  # basis r at tau = 1
    for r in range(d + 1):
        coeff = np.array([1.0])
        for s in range(d + 1):
            if s != r:
                coeff = np.convolve(coeff, [1.0, -tau[s]]) / (tau[r] - tau[s])
        D[r] = np.polyval(coeff, 1.0)
        dcoeff = np.polyder(coeff)
        for j in range(d + 1):
            C[r, j] = np.polyval(dcoeff, tau[j])
    return tau, C, D


def lagrange_eval(tau: np.ndarray, values: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Evaluate the interpolating polynomial through (tau, values) at s (all in [0, 1])."""
    s = np.atleast_1d(s)
    out = np.zeros((len(s), values.shape[1]))
    for r in range(len(tau)):
        basis = np.ones_like(s)
        for q in range(len(tau)):
            if q != r:
                basis = basis * (s - tau[q]) / (tau[r] - tau[q])
        out += basis[:, None] * values[r][None, :]
    return out


def _sx(fn: ca.Function) -> ca.Function:
    return fn.expand() if fn.is_a("MXFunction") else fn


def split_outputs(model: CasadiModel, y) -> tuple:
    """Split `outputs(x, u, p)` into (phi, tau_s, E_kin, E_pot), whether the
    Function returns one stacked vector or four outputs."""
    ns = len(model.springs)
    if isinstance(y, (list, tuple)):
        if len(y) == 4:
            return tuple(y)
        y = y[0]
    return y[:ns], y[ns:2 * ns], y[2 * ns], y[2 * ns + 1]


def velocity_index(model: CasadiModel, body: str | None) -> int:
    """Index in x of the velocity of `body` (name or coordinate); default the link."""
    if body is None:
        return model.link_velocity_index
    for b in model.bodies:
        if body in (b.name, b.coordinate):
            for cand in (f"{b.coordinate}_dot", f"d{b.coordinate}", f"{b.coordinate}dot"):
                if cand in model.state_names:
                    return model.state_names.index(cand)
    raise RequestError(f"no body named {body!r} with a velocity state; bodies: "
                       + ", ".join(b.name for b in model.bodies))


def initial_state(model: CasadiModel, q0: float = 0.0) -> np.ndarray:
    """Rest state with the link at `q0` and every spring unloaded.

    Angles start at 0 except the link (q0) and the bodies tied to it through
    springs only (each spring's input body takes its output body's angle), so
    that for M-S-L the motor starts at q0 and for M-S-B-C-L at 0.
    """
    x0 = np.zeros(model.nx)
    coord = {b.name: b.coordinate for b in model.bodies}
    angle = {model.state_names[model.link_angle_index]: q0}
    changed = True
    while changed:
        changed = False
        for s in model.springs:
            ci, co = coord.get(s.input_body), coord.get(s.output_body)
            if co in angle and ci not in angle and ci is not None:
                angle[ci] = angle[co]
                changed = True
    for name, val in angle.items():
        if name in model.state_names:
            x0[model.state_names.index(name)] = val
    return x0


@dataclass
class Solution:
    """Result of one OCP solve (see `testbed.report` for the outputs).

    Attributes
    ----------
    status : str
        Ipopt's return status.
    objective : float
        Achieved ``direction * v(t_f)`` (the maximized velocity) [rad/s].
    final_velocity : float
        Signed final velocity of the objective body [rad/s].
    phases : list of PhaseTrajectory
        Per-phase trajectory at the collocation points.
    durations : list of float
    iterations : int
    wall_time : float
        Seconds in Ipopt (this start only).
    """

    spec: OcpSpec
    model_name: str
    status: str
    objective: float
    final_velocity: float
    phases: list
    durations: list
    iterations: int
    wall_time: float
    params: np.ndarray
    w: np.ndarray = field(repr=False, default=None)
    intervals: list = field(repr=False, default_factory=list)  # per phase: (tau, X (N,d+1,nx), U (N,nu), h)
    info: dict = field(default_factory=dict)  # globalization record, simulation check, ...

    @property
    def success(self) -> bool:
        return self.status in SUCCESS_STATUSES

    @property
    def tf(self) -> float:
        return float(sum(self.durations))

    @property
    def switch_times(self) -> list:
        return list(np.cumsum(self.durations)[:-1])

    @property
    def sequence(self) -> tuple:
        return self.spec.sequence

    def phase_index(self, t: np.ndarray) -> np.ndarray:
        """Phase active at global times t (zero-length phases are skipped)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        starts = np.concatenate([[0.0], np.cumsum(self.durations)])
        P = np.searchsorted(starts[1:-1], t, side="right")
        nonzero = [i for i, T in enumerate(self.durations) if T > 0] or [len(self.durations) - 1]
        # move indices of zero-length phases to the next phase with time in it
        fix = {i: next((j for j in nonzero if j >= i), nonzero[-1]) for i in range(len(self.durations))}
        return np.array([fix[int(i)] for i in P], dtype=int)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """States (collocation polynomials), controls and phase index at global times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        nx, nu = self.phases[0].x.shape[1], self.phases[0].u.shape[1]
        X = np.zeros((len(t), nx))
        U = np.zeros((len(t), nu))
        P = self.phase_index(t)
        starts = np.concatenate([[0.0], np.cumsum(self.durations)])
        for p in np.unique(P):
            idx = np.where(P == p)[0]
            tau, Xp, Up, h = self.intervals[p]
            if h <= 0:
                X[idx], U[idx] = Xp[0, 0], Up[0]
                continue
            s = t[idx] - starts[p]
            k = np.clip((s // h).astype(int), 0, Xp.shape[0] - 1)
            r = (s - k * h) / h
            basis = np.ones((len(idx), len(tau)))
            for a in range(len(tau)):
                for b in range(len(tau)):
                    if a != b:
                        basis[:, a] *= (r - tau[b]) / (tau[a] - tau[b])
            X[idx] = np.einsum("na,nax->nx", basis, Xp[k])
            U[idx] = Up[k]
        return X, U, P


class Ocp:
    """A transcribed multi-phase OCP; build with `build_ocp`, solve many times."""

    def __init__(self, model: CasadiModel, spec: OcpSpec):
        self.model = model
        self.spec = spec
        self.modes = [model.mode(m) for m in spec.sequence]  # raises UnknownModeError
        self.vidx = velocity_index(model, spec.body)
        self._build()

    # --- transcription ------------------------------------------------------
    def _build(self) -> None:
        model, spec = self.model, self.spec
        nx, nu = model.nx, model.nu
        p = ca.SX.sym("p", model.n_params)
        direction = ca.SX.sym("direction")
        out_fn = _sx(model.functions["outputs"])
        ns = len(model.springs)
        w, g = [], []
        self._g_kind = []  # per g row: ("eq",) | ("phi", s) | ("tau", s) | ("tf",) | ("floor",)
        nw = [0]

        def var(shape):
            n = int(np.prod(shape))
            v = ca.SX.sym(f"w{nw[0]}", n)
            idx = np.arange(nw[0], nw[0] + n).reshape(shape)
            nw[0] += n
            w.append(v)
            return v, idx

        self._g_phase = []  # per g row: the phase it belongs to (None: whole problem)
        current = [None]

        def add_g(expr, kind):
            g.append(expr)
            self._g_kind.extend([kind] * expr.numel())
            self._g_phase.extend([current[0]] * expr.numel())

        # tau_s = k phi (no hysteresis): one row per spring carries both limits
        self._linear_spring = [_spring_gain(model, model.functions["outputs"], model.p0(), s) is not None
                               for s in range(ns)]

        def path(xk, uk):
            phi, tau, _, _ = split_outputs(model, out_fn(xk, uk, p))
            for s in range(ns):
                add_g(phi[s], ("phi", s))
                if not self._linear_spring[s]:
                    add_g(tau[s], ("tau", s))

        self.idx_T, self.idx_X, self.idx_U, self.idx_end, self.colloc = [], [], [], [], []
        T_all = []
        x_prev_end = None
        for ph, (mode, col) in enumerate(zip(self.modes, spec.collocation)):
            current[0] = ph
            f = _sx(model.f(mode.name))
            gmap = _sx(model.g(mode.name))
            tau, C, D = _collocation_matrices(col.scheme, col.degree)
            self.colloc.append(tau)
            d, N = col.degree, col.intervals
            T, iT = var((1,))
            T_all.append(T)
            h = T / N
            Xs, Us = [], []
            iX = np.zeros((N, d + 1, nx), dtype=int)
            iU = np.zeros((N, nu), dtype=int)
            # Radau's last point is tau = 1: it *is* the next interval's start,
            # so those states are shared variables (no continuity rows)
            radau = col.scheme == "radau"
            for k in range(N):
                if radau and k > 0:
                    xc, ic = var((d, nx))
                    start, istart = Xs[k - 1][d], iX[k - 1, d]
                    Xk = [start] + [xc[j * nx:(j + 1) * nx] for j in range(d)]
                    iX[k, 0], iX[k, 1:] = istart, ic
                else:
                    xk, ik = var((d + 1, nx))
                    Xk = [xk[j * nx:(j + 1) * nx] for j in range(d + 1)]
                    iX[k] = ik
                uk, iu = var((nu,))
                iU[k] = iu
                Xs.append(Xk)
                Us.append(uk)
            if radau:
                xend, iend = Xs[-1][d], iX[N - 1, d]
            else:
                xend, iend = var((nx,))
            # phase start: reset map of the entered mode
            if x_prev_end is not None:
                add_g(Xs[0][0] - gmap(x_prev_end, p), ("eq",))
            path(Xs[0][0], Us[0])
            for k in range(N):
                Xk, uk = Xs[k], Us[k]
                for j in range(1, d + 1):
                    dx = sum(C[r, j] * Xk[r] for r in range(d + 1))
                    add_g(dx - h * f(Xk[j], uk, p), ("eq",))
                    path(Xk[j], uk)
                if not radau:
                    xe = sum(D[r] * Xk[r] for r in range(d + 1))
                    nxt = Xs[k + 1][0] if k + 1 < N else xend
                    add_g(nxt - xe, ("eq",))
            if col.scheme == "legendre":
                path(xend, Us[-1])
            x_prev_end = xend
            self.idx_T.append(int(iT[0]))
            self.idx_X.append(iX)
            self.idx_U.append(iU)
            self.idx_end.append(iend)
        current[0] = None
        add_g(sum(T_all), ("tf",))
        v_end = _terminal(model, spec, x_prev_end, p, self.vidx)
        add_g(direction * v_end, ("floor",))
        J = -direction * v_end
        self.nw = nw[0]
        self.ng = len(self._g_kind)
        self._nlp = {"x": ca.vertcat(*w), "p": ca.vertcat(p, direction), "f": J, "g": ca.vertcat(*g)}
        self._solvers: dict[str, ca.Function] = {}
        t0 = time.perf_counter()
        self.solver = self._solver("fast")
        self.build_time = time.perf_counter() - t0

    def _solver(self, variant: str) -> ca.Function:
        """The Ipopt instance of an option `variant` (built on first use).

        ``fast``: adaptive barrier (10x fewer iterations on most starts);
        ``careful`` / ``floor``: monotone barrier, warm start near the guess.
        """
        if variant not in self._solvers:
            ipopt = dict(IPOPT_DEFAULTS)
            if variant in ("careful", "floor"):
                ipopt.update({"mu_strategy": "monotone", "warm_start_init_point": "yes",
                              "mu_init": 1e-3, "warm_start_bound_push": 1e-6,
                              "warm_start_mult_bound_push": 1e-6, "max_iter": 1500})
            ipopt.update(self.spec.ipopt)
            self._solvers[variant] = ca.nlpsol(f"ocp_{variant}", "ipopt", self._nlp,
                                               {"ipopt": ipopt, "print_time": False,
                                                "error_on_fail": False})
        return self._solvers[variant]

    # --- bounds -------------------------------------------------------------
    def _bounds(self, pv: np.ndarray, spec: OcpSpec, x0: np.ndarray):
        model = self.model
        val = dict(zip(model.param_names, pv))

        def limit(key):
            name = model.limits.get(key)
            return float(val[name]) if name is not None else math.inf

        lbx = -np.inf * np.ones(self.nw)
        ubx = np.inf * np.ones(self.nw)
        u_max = limit("u")
        for key, name in model.limits.items():
            if val.get(name, 0.0) < 0:
                raise RequestError(f"bound {key} = {name} = {val[name]} is negative: no trajectory can hold it")
        state_limits = {model.state_names.index(k): limit(k) for k in model.limits
                        if k in model.state_names}
        for ph, mode in enumerate(self.modes):
            iX, iU, iend = self.idx_X[ph], self.idx_U[ph], self.idx_end[ph]
            for si, lim in state_limits.items():
                lbx[iX[:, :, si]] = -lim
                ubx[iX[:, :, si]] = lim
                lbx[iend[si]], ubx[iend[si]] = -lim, lim
            if mode.motor_locked:
                lbx[iU], ubx[iU] = 0.0, 0.0
            else:
                lbx[iU], ubx[iU] = -u_max, u_max
            lbx[self.idx_T[ph]] = 0.0
            ubx[self.idx_T[ph]] = spec.horizon
        lbx[self.idx_X[0][0, 0]] = x0
        ubx[self.idx_X[0][0, 0]] = x0
        # spring limits; when tau_s = K phi makes one bound imply the other, keep
        # only the tighter one (two identical active rows make the KKT system singular)
        out = model.functions["outputs"]
        nsp = len(model.springs)
        keep = {}
        for s, spring in enumerate(model.springs):
            phi_max = float(val[spring.phi_max]) if spring.phi_max else math.inf
            tau_max = float(val[spring.tau_max]) if spring.tau_max else math.inf
            if self._linear_spring[s]:
                k_eff = _spring_gain(model, out, pv, s)
                if k_eff is None:
                    raise RequestError(f"spring {spring.name}: tau_s is not proportional to phi for these "
                                       "parameters; build the OCP with them as the model's values")
                if abs(k_eff) > 0:
                    phi_max = min(phi_max, tau_max / abs(k_eff))
                tau_max = math.inf
            keep[s] = (phi_max, tau_max)
        lbg = np.zeros(self.ng)
        ubg = np.zeros(self.ng)
        for i, kind in enumerate(self._g_kind):
            if kind[0] == "phi":
                lbg[i], ubg[i] = -keep[kind[1]][0], keep[kind[1]][0]
            elif kind[0] == "tau":
                lbg[i], ubg[i] = -keep[kind[1]][1], keep[kind[1]][1]
            elif kind[0] == "floor":
                lbg[i], ubg[i] = -np.inf, np.inf
            elif kind[0] == "tf":
                if spec.tf is not None:
                    lbg[i] = ubg[i] = spec.tf
                else:
                    lbg[i], ubg[i] = spec.tf_min, spec.tf_max
        # the start must satisfy the bounds it is held to
        phi0, tau0, _, _ = split_outputs(model, out(x0, 0.0, pv))
        phi0, tau0 = np.atleast_1d(np.array(phi0, dtype=float)).ravel(), np.atleast_1d(np.array(tau0, dtype=float)).ravel()
        for s in range(nsp):
            pm, tm = (float(val[model.springs[s].phi_max]) if model.springs[s].phi_max else math.inf,
                      float(val[model.springs[s].tau_max]) if model.springs[s].tau_max else math.inf)
            if abs(phi0[s]) > pm + 1e-12 or abs(tau0[s]) > tm + 1e-12:
                raise RequestError(f"the initial state deflects spring {model.springs[s].name} by "
                                   f"{phi0[s]:.4g} rad ({tau0[s]:.4g} N*m), beyond its limits "
                                   f"{pm:.4g} rad / {tm:.4g} N*m")
        for si, lim in state_limits.items():
            if abs(x0[si]) > lim + 1e-12:
                raise RequestError(f"initial {model.state_names[si]} = {x0[si]:.4g} is outside "
                                   f"its bound |{model.state_names[si]}| <= {lim:.4g}")
        return lbx, ubx, lbg, ubg

    # --- guesses --------------------------------------------------------------
    def w_from_phases(self, phases: Sequence[PhaseTrajectory], x0: np.ndarray) -> np.ndarray:
        """Decision vector interpolating a trajectory (phase by phase, by position)."""
        w = np.zeros(self.nw)
        for ph in range(len(self.modes)):
            src = phases[ph] if ph < len(phases) else None
            tau = self.colloc[ph]
            iX, iU, iend = self.idx_X[ph], self.idx_U[ph], self.idx_end[ph]
            N = iX.shape[0]
            if src is None:
                T = 0.0
                xs = lambda s, _x=x0: np.repeat(_x[None], len(np.atleast_1d(s)), axis=0)  # noqa: E731
                us = lambda s: np.zeros((len(np.atleast_1d(s)), self.model.nu))  # noqa: E731
            else:
                T = max(float(src.duration), 0.0)
                xs, us = src.x_at, src.u_at
            w[self.idx_T[ph]] = T
            h = T / N
            for k in range(N):
                s = (k + tau) * h
                w[iX[k].ravel()] = xs(s).ravel()
                w[iU[k]] = us(np.array([(k + 0.5) * h]))[0]
            w[iend] = xs(np.array([T]))[0]
        return w

    # --- solving ------------------------------------------------------------
    def solve(self, params: np.ndarray | Mapping[str, float] | None = None,
              guess: "Solution | Sequence[PhaseTrajectory] | np.ndarray | None" = None,
              spec: OcpSpec | None = None, raise_on_failure: bool = True,
              variant: str = "fast", floor: float | None = None) -> Solution:
        """Solve once from `guess` (a Solution, phase trajectories or a raw vector).

        Parameters
        ----------
        params : array or mapping, optional
            Full parameter vector, or overrides of the model's set by name.
        guess : Solution, list of PhaseTrajectory or ndarray, optional
            Initial guess; default: rest at the initial state, equal phases.
        spec : OcpSpec, optional
            Same structure as the built spec, other t_f / q0 / direction.
        raise_on_failure : bool
            Raise `SolverError` on a non-success Ipopt status (default).
        variant : {"fast", "careful", "floor"}
            Ipopt option set (see `_solver`).
        floor : float, optional
            Require ``direction * v(t_f) >= floor`` (a value known attainable).

        Examples
        --------
        >>> ocp = build_ocp(model, OcpSpec(("BRK", "SEA"), tf=1.0))   # doctest: +SKIP
        >>> sol = ocp.solve(model.p0(), guess)                        # doctest: +SKIP
        """
        spec = self.spec if spec is None else spec
        if spec.structure != self.spec.structure:
            raise RequestError("spec differs from the built OCP in sequence, collocation or body; build a new Ocp")
        pv = self.params(params)
        x0 = initial_state(self.model, spec.q0) if spec.x0 is None else np.asarray(spec.x0, dtype=float)
        lbx, ubx, lbg, ubg = self._bounds(pv, spec, x0)
        if floor is not None:
            lbg[self._g_kind.index(("floor",))] = floor
        if guess is None:
            n = len(self.modes)
            guess = [PhaseTrajectory(m.name, spec.horizon / n, np.array([0.0]), x0[None],
                                     np.array([0.0]), np.zeros((1, self.model.nu))) for m in self.modes]
        if isinstance(guess, Solution):
            w0 = guess.w if guess.w is not None and len(guess.w) == self.nw and guess.spec.structure == self.spec.structure \
                else self.w_from_phases(guess.phases, x0)
        elif isinstance(guess, np.ndarray):
            w0 = guess
        else:
            w0 = self.w_from_phases(guess, x0)
        w0 = np.clip(w0, lbx, ubx)
        direction = spec.objective_direction
        t0 = time.perf_counter()
        solver = self._solver(variant)
        res = solver(x0=w0, p=np.append(pv, direction), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        status = stats.get("return_status", "unknown")
        w = np.array(res["x"]).ravel()
        sol = self._solution(spec, pv, w, status, int(stats.get("iter_count", -1)), wall)
        sol.info["variant"] = variant
        if floor is not None:
            sol.info["floor"] = floor
        if not sol.success:
            sol.info["worst_constraint"] = self._worst(np.array(res["g"]).ravel(), lbg, ubg, w, lbx, ubx)
        if raise_on_failure and not sol.success:
            raise solver_error(
                status,
                f"Ipopt did not converge for {self.model.name} {'->'.join(spec.sequence)} "
                f"({_describe(spec)}): {status}; {sol.info['worst_constraint']}")
        return sol

    def _worst(self, gv, lbg, ubg, w, lbx, ubx) -> str:
        """Where the returned point violates the problem most: phase and constraint, as text."""
        gviol = np.maximum(np.maximum(lbg - gv, gv - ubg), 0.0)
        xviol = np.maximum(np.maximum(lbx - w, w - ubx), 0.0)
        if max(gviol.max(initial=0.0), xviol.max(initial=0.0)) <= 1e-6:
            return "the last iterate satisfies every constraint (the failure is in optimality)"
        names = {"eq": "dynamics/continuity (collocation or reset map)", "tf": "total time t_f",
                 "floor": "final-velocity floor"}
        if gviol.max(initial=0.0) >= xviol.max(initial=0.0):
            i = int(np.argmax(gviol))
            kind, ph = self._g_kind[i], self._g_phase[i]
            if kind[0] in ("phi", "tau"):
                spring = self.model.springs[kind[1]].name
                what = f"spring {spring} {'deflection |phi|' if kind[0] == 'phi' else 'torque |tau_s|'} limit"
            else:
                what = names.get(kind[0], str(kind))
            where = f"phase {ph + 1} ({self.modes[ph].name})" if ph is not None else "the whole horizon"
            return f"largest violation {gviol[i]:.3g} in {where}: {what}"
        i = int(np.argmax(xviol))
        for ph, (iX, iU) in enumerate(zip(self.idx_X, self.idx_U)):
            if i in iX:
                state = self.model.state_names[int(np.argwhere(iX == i)[0][-1])]
                return f"largest violation {xviol[i]:.3g} in phase {ph + 1} ({self.modes[ph].name}): bound on {state}"
            if i in iU:
                return f"largest violation {xviol[i]:.3g} in phase {ph + 1} ({self.modes[ph].name}): bound on u"
        return f"largest violation {xviol[i]:.3g}: a phase duration bound"

    def params(self, params=None) -> np.ndarray:
        if params is None:
            return self.model.p0()
        if isinstance(params, Mapping):
            return self.model.p0(**params)
        pv = np.asarray(params, dtype=float).ravel()
        if len(pv) != self.model.n_params:
            raise RequestError(f"parameter vector has {len(pv)} entries, the model {self.model.n_params}")
        return pv

    def _solution(self, spec, pv, w, status, iters, wall) -> Solution:
        phases, intervals, durations = [], [], []
        for ph, mode in enumerate(self.modes):
            T = max(float(w[self.idx_T[ph]]), 0.0)
            iX, iU = self.idx_X[ph], self.idx_U[ph]
            N, d1, nx = iX.shape
            tau = self.colloc[ph]
            h = T / N
            X = w[iX]
            U = w[iU]
            ts = ((np.arange(N)[:, None] + tau[None, :]) * h).ravel()
            xs = X.reshape(N * d1, nx)
            ts = np.append(ts, T)
            xs = np.vstack([xs, w[self.idx_end[ph]]])
            order = np.argsort(ts, kind="stable")
            phases.append(PhaseTrajectory(mode.name, T, ts[order], xs[order], np.arange(N) * h, U))
            intervals.append((tau, X, U, h))
            durations.append(T)
        v = float(_terminal(self.model, spec, w[self.idx_end[-1]], pv, self.vidx))
        return Solution(spec=spec, model_name=self.model.name, status=status,
                        objective=spec.objective_direction * v, final_velocity=v,
                        phases=phases, durations=durations, iterations=iters, wall_time=wall,
                        params=pv, w=w, intervals=intervals)


def _terminal(model: CasadiModel, spec: OcpSpec, x_end, p, vidx: int):
    """The maximized quantity at t_f: a body's velocity, or the model Function `spec.objective`."""
    if spec.objective is None:
        return x_end[vidx]
    fn = model.functions[spec.objective]
    return fn(x_end, p) if isinstance(x_end, ca.SX) else float(fn(x_end, p))


def _spring_gain(model: CasadiModel, out: ca.Function, pv: np.ndarray, s: int) -> float | None:
    """dtau_s/dphi of spring s if tau_s = k * phi at random states (no hysteresis), else None."""
    rng = np.random.default_rng(0)
    ks = []
    for _ in range(3):
        x = rng.normal(size=model.nx) * 0.1
        phi, tau, _, _ = split_outputs(model, out(x, rng.normal(), pv))
        phi, tau = float(np.array(phi).ravel()[s]), float(np.array(tau).ravel()[s])
        if abs(phi) < 1e-9:
            return None
        ks.append(tau / phi)
    if max(ks) - min(ks) > 1e-9 * max(1.0, abs(ks[0])):
        return None
    return ks[0]


def _describe(spec: OcpSpec) -> str:
    tf = f"t_f = {spec.tf:g} s" if spec.tf is not None else f"t_f <= {spec.tf_max:g} s"
    return f"{tf}, q0 = {math.degrees(spec.q0):g} deg"


def build_ocp(model: CasadiModel, spec: OcpSpec) -> Ocp:
    """Transcribe `spec` for `model` into a reusable Ipopt solver.

    Examples
    --------
    >>> ocp = build_ocp(model, OcpSpec(("SEA",), tf=1.0))    # doctest: +SKIP
    >>> ocp.solve().objective                               # doctest: +SKIP
    """
    return Ocp(model, spec)


def with_bounds(spec: OcpSpec, **changes) -> OcpSpec:
    """`spec` with other t_f / q0 / direction (same structure, same solver)."""
    return dataclasses.replace(spec, **changes)
