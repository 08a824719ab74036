"""Globalization: find the best of the many local optima of the launch OCP.

A single cold Ipopt start lands anywhere (BRK->SEA from rest: 2.48 rad/s where
SEA-only reaches 5.8).  `optimize` combines, at one problem:

1. **Structural starts** -- the consistency rules turned into initial guesses.
   * Continuation in t_f: the best solution at the previous, shorter t_f with
     a rest prefix (`prepend_rest`; only if the first mode holds the system at
     rest with u = 0, e.g. BRK, or SEA at q = 0).  It is feasible and has the
     previous objective.
   * Mode embedding: a solution of a suffix sequence (SEA-only) in the last
     phases with the leading phases at T_p = 0 (`embed`; the transcription
     allows zero-length phases).  BRK->SEA from SEA, STG->SEA from SEA.
   * Continuation in q0: the neighbour's solution (forward, then a backward
     pass in `experiments.sweep`).
2. **Dynamically consistent starts** (`rollout_starts`): forward simulations
   (RK4) of feedback laws -- charge the spring in either direction during the
   first phase (for a fraction of the horizon or the full-charge time
   phi_max / u_max), then hold, push at u_max or pump at resonance (motor
   velocity in phase with the spring output), clipped to the theta / phi
   bounds; a shorter horizon too when t_f is free.  They are ranked so the
   first few differ in structure and alternate the charge direction.  For a
   torque-source motor the same laws are tracked by tau_m = tau_s +
   J_m (u_des - theta_dot) / 10 ms.
3. **Best of** all successful starts; each start's label, Ipopt status,
   objective, iterations and time are kept in ``solution.info["starts"]``.
   `SolverError` (with every status) if none succeeded -- never a fake optimum.
4. **Floor repair**: if the best is below the value of a structural start (a
   feasible trajectory with that value exists), that start is re-solved with
   the monotone barrier and a warm start, then with ``v(t_f) >= floor`` as a
   constraint.  This makes BSA >= SEA and BSA(t_f) non-decreasing hold by
   construction whenever Ipopt converges at all.
5. **Friction-smoothing continuation** as the last resort when every start
   fails: solve with ``model.eps`` x 10, re-solve from there at the true eps.

Ipopt runs with the adaptive barrier (10x fewer iterations than monotone on
these problems) and MUMPS scaling off (`testbed.optimal.ocp.IPOPT_DEFAULTS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from testbed.errors import RequestError, solver_error
from testbed.model import CasadiModel
from testbed.optimal.ocp import Ocp, OcpSpec, PhaseTrajectory, Solution, initial_state, split_outputs
from testbed.optimal.simulate import rollout


@dataclass(frozen=True)
class Start:
    """One initial guess with a label for the record."""

    label: str
    phases: Sequence[PhaseTrajectory] | Solution


class Laws:
    """Feedback laws for guesses, aware of the model's bounds."""

    def __init__(self, model: CasadiModel, p: np.ndarray):
        self.model = model
        val = dict(zip(model.param_names, p))
        self.u_max = float(val[model.limits["u"]]) if "u" in model.limits else 1.0
        self.theta_max = float(val[model.limits["theta"]]) if "theta" in model.limits else math.inf
        sp = model.springs[0] if model.springs else None
        self.phi_max = float(val[sp.phi_max]) if sp and sp.phi_max else math.inf
        if sp and sp.tau_max:
            # keep |tau_s| inside its bound too (K from the outputs at phi = 1 rad-equivalent)
            self.phi_max = min(self.phi_max, self._phi_for_tau(p, float(val[sp.tau_max])))
        coord = {b.name: b.coordinate for b in model.bodies}
        out_c = coord.get(sp.output_body) if sp else None
        self.v_out = _velocity_of(model, out_c)
        self.out = model.functions["outputs"]
        self.p = p
        self.torque = model.motor_source == "torque"
        if self.torque:
            # torque-source motor: a velocity law becomes tau_m = tau_s + J_m (u_des - theta_dot) / t_v
            self.tau_max = float(val[model.limits["u"]]) if "u" in model.limits else math.inf
            vel = model.limits.get("theta_dot")
            self.u_max = float(val[vel]) if vel else float(val.get("M.u_max", 1.5))
            self.theta_dot = _velocity_of(model, model.bodies[0].coordinate)
            self.j_m = float(model.bodies[0].inertia)

    def _phi_for_tau(self, p, tau_max):
        x = np.zeros(self.model.nx)
        x[0] = 0.1
        phi, tau, _, _ = split_outputs(self.model, self.model.functions["outputs"](x, 0.0, p))
        phi, tau = float(np.array(phi).ravel()[0]), float(np.array(tau).ravel()[0])
        if abs(tau) < 1e-12:
            return math.inf
        return tau_max * abs(phi / tau)

    def _phi(self, x):
        if not self.model.springs:
            return 0.0
        return float(np.array(split_outputs(self.model, self.out(x, 0.0, self.p))[0]).ravel()[0])

    def _safe(self, u, x):
        s = np.sign(u)
        if s == 0:
            return 0.0
        if s * x[0] >= 0.97 * self.theta_max or s * self._phi(x) >= 0.95 * self.phi_max:
            return 0.0
        return u

    def _command(self, velocity_law: Callable) -> Callable:
        if not self.torque:
            return velocity_law

        def law(t, x):
            tau_s = (float(np.array(split_outputs(self.model, self.out(x, 0.0, self.p))[1]).ravel()[0])
                     if self.model.springs else 0.0)
            u_des = velocity_law(t, x)
            tau = tau_s + self.j_m * (u_des - x[self.theta_dot]) / 0.01
            return float(np.clip(tau, -self.tau_max, self.tau_max))
        return law

    def push(self, sign: int) -> Callable:
        return self._command(lambda t, x: self._safe(sign * self.u_max, x))

    def hold(self) -> Callable:
        return self._command(lambda t, x: 0.0)

    def pump(self, sign: int) -> Callable:
        def law(t, x):
            v = x[self.v_out] if self.v_out is not None else 0.0
            s = sign if abs(v) < 1e-2 else np.sign(v)
            return self._safe(s * self.u_max, x)
        return self._command(law)


def _velocity_of(model: CasadiModel, coordinate: str | None) -> int | None:
    if coordinate is None:
        return None
    for cand in (f"{coordinate}_dot", f"d{coordinate}", f"{coordinate}dot"):
        if cand in model.state_names:
            return model.state_names.index(cand)
    return None


def rollout_starts(model: CasadiModel, p: np.ndarray, spec: OcpSpec, n_max: int = 6) -> list[Start]:
    """Dynamically consistent starts: charge / push / pump / hold laws over a few
    switching times, simulated forward (`rollout`)."""
    laws = Laws(model, p)
    x0 = initial_state(model, spec.q0)
    d = spec.objective_direction
    H = spec.horizon
    n = len(spec.sequence)
    combos: list[tuple[str, list[float], list[Callable]]] = []
    if n == 1:
        for lab, law in (("pump-", laws.pump(-d)), ("push+", laws.push(d)), ("pump+", laws.pump(d)),
                         ("push-", laws.push(-d)), ("hold", laws.hold())):
            combos.append((lab, [H], [law]))
            if spec.tf is None:
                combos.append((lab + "/half", [0.6 * H], [law]))
    else:
        # ranked so that the first few cover different structures: the sum of
        # the ranks of (switch fraction, law, charge sign, horizon) orders them
        # first-phase durations: fractions of the horizon and the time to charge
        # the spring fully at u_max (t_c), ranked; near-duplicates dropped
        t_c = min(laws.phi_max, laws.theta_max) / max(laws.u_max, 1e-9)
        T1s = []
        for T1 in (0.3 * H, t_c, 0.45 * H, 0.6 * H, H - t_c, 0.15 * H, 0.75 * H):
            if 0.05 * H <= T1 <= 0.9 * H and all(abs(T1 - o) > 0.04 * H for o in T1s):
                T1s.append(T1)
        horizons = (1.0,) if spec.tf is not None else (1.0, 0.6)
        ranked = []
        for fi, T1 in enumerate(T1s):
            f = T1 / H
            for si, sg in enumerate((-d, d)):
                for hi, hf in enumerate(horizons):
                    for li, (lab, law) in enumerate((("hold", laws.hold()), ("push", laws.push(d)),
                                                     ("pump", laws.pump(-sg)))):
                        T = [f * H * hf] + [(1 - f) * H * hf / (n - 1)] * (n - 1)
                        name = f"charge{'+' if sg > 0 else '-'}@{f * H * hf:.3g}s/{lab}" + ("" if hf == 1 else f"/T{hf:g}")
                        ranked.append((fi + li + hi, fi, si, name, T, [laws.push(sg)] + [law] * (n - 1)))
        ranked.sort(key=lambda r: (r[0], r[1]))
        # alternate the charge direction: which one wins flips with the horizon
        by_sign = [[r for r in ranked if r[2] == 0], [r for r in ranked if r[2] == 1]]
        ranked = [r for pair in zip(*by_sign) for r in pair]
        combos = [(name, T, ls) for _, _, _, name, T, ls in ranked]
    order = list(range(len(combos))) if n > 1 else _diverse_order(len(combos))
    if spec.tf is None:
        n_max = int(round(1.5 * n_max))  # two horizons per structure; these solves are short
    starts = []
    for i in order[:n_max]:
        lab, T, ls = combos[i]
        phases = rollout(model, p, x0, list(zip(spec.sequence, T, ls)))
        starts.append(Start(lab, phases))
    return starts


def _diverse_order(n: int) -> list[int]:
    """0, n/2, n/4, 3n/4, ... (a van der Corput order over the combo list)."""
    seen, order = set(), []
    k = 1
    while len(order) < n:
        for j in range(k):
            i = int((j + 0.5) * n / k)
            if i not in seen:
                seen.add(i)
                order.append(i)
        k *= 2
    return order


def prepend_rest(phases: Sequence[PhaseTrajectory], dt: float) -> list[PhaseTrajectory]:
    """Prefix `dt` seconds of rest (u = 0, state = start) to the first phase."""
    first = phases[0]
    x0 = first.x[0]
    t = np.concatenate([[0.0], first.t + dt]) if dt > 0 else first.t
    x = np.vstack([x0[None], first.x]) if dt > 0 else first.x
    tu = np.concatenate([[0.0], first.tu + dt]) if dt > 0 else first.tu
    u = np.vstack([np.zeros_like(first.u[:1]), first.u]) if dt > 0 else first.u
    return [PhaseTrajectory(first.mode, first.duration + dt, t, x, tu, u), *phases[1:]]


def embed(phases: Sequence[PhaseTrajectory], sequence: Sequence[str]) -> list[PhaseTrajectory] | None:
    """Place a solution of a suffix of `sequence` in its last phases, the
    leading extra phases at zero duration.  None if it is not a suffix."""
    modes = [ph.mode for ph in phases]
    k = len(sequence) - len(modes)
    if k < 0 or list(sequence[k:]) != modes:
        return None
    x0 = phases[0].x[0]
    lead = [PhaseTrajectory(m, 0.0, np.array([0.0]), x0[None], np.array([0.0]), np.zeros_like(phases[0].u[:1]))
            for m in sequence[:k]]
    return lead + list(phases)


def rest_holding(model: CasadiModel, mode: str, p: np.ndarray, x0: np.ndarray) -> bool:
    """True if `mode` keeps the system at rest at x0 with u = 0."""
    if model.motor_source == "torque":
        return False
    xdot = np.array(model.f(mode)(x0, 0.0, p)).ravel()
    return bool(np.all(np.abs(xdot) < 1e-9))


def solve_point(ocp: Ocp, p: np.ndarray, spec: OcpSpec, starts: Sequence[Start],
                floor: float | None = None, floor_start: Start | None = None) -> Solution:
    """Best successful solve over `starts`; repair against a known `floor`.

    Parameters
    ----------
    floor : float, optional
        A value known to be attainable (from `floor_start`, a feasible
        embedding).  If the best start stays below it, `floor_start` is
        re-solved carefully (monotone barrier, then an explicit floor
        constraint).

    Raises
    ------
    SolverError
        No start succeeded; the message lists every start's Ipopt status.
    """
    record = []
    best: Solution | None = None
    for st in starts:
        try:
            sol = ocp.solve(p, st.phases, spec=spec, raise_on_failure=False)
        except RequestError:
            raise
        record.append({"start": st.label, "status": sol.status, "objective": sol.objective,
                       "iterations": sol.iterations, "wall_time": sol.wall_time})
        if sol.success and (best is None or sol.objective > best.objective):
            best = sol
    tol = 1e-6
    if floor is not None and floor_start is not None and (best is None or best.objective < floor - tol):
        for variant in ("careful", "floor"):
            sol = ocp.solve(p, floor_start.phases, spec=spec, raise_on_failure=False, variant=variant,
                            floor=floor - 1e-7 if variant == "floor" else None)
            record.append({"start": f"{floor_start.label}/{variant}", "status": sol.status,
                           "objective": sol.objective, "iterations": sol.iterations,
                           "wall_time": sol.wall_time})
            if sol.success and (best is None or sol.objective > best.objective):
                best = sol
            if best is not None and best.objective >= floor - tol:
                break
    if best is None:
        # friction smoothing: solve with eps x 10, then re-solve at the true eps
        best = _smoothed(ocp, p, spec, starts, record)
    if best is None:
        statuses = ", ".join(f"{r['start']}: {r['status']}" for r in record)
        kinds = [r["status"] for r in record]
        status = max(set(kinds), key=kinds.count) if kinds else "no start"  # the most frequent status
        raise solver_error(status, f"no start converged for {ocp.model.name} {'->'.join(spec.sequence)} "
                                   f"({_fmt(spec)}); {statuses}")
    best.info["starts"] = record
    best.info["wall_time_total"] = float(sum(r["wall_time"] for r in record))
    best.info["iterations_total"] = int(sum(max(r["iterations"], 0) for r in record))
    return best


def _smoothed(ocp, p, spec, starts, record):
    if "model.eps" not in ocp.model.param_names:
        return None
    i = ocp.model.param_index("model.eps")
    ps = np.array(p, dtype=float)
    ps[i] *= 10
    for st in starts[:3]:
        s1 = ocp.solve(ps, st.phases, spec=spec, raise_on_failure=False)
        if not s1.success:
            continue
        s2 = ocp.solve(p, s1, spec=spec, raise_on_failure=False)
        record.append({"start": f"{st.label}/eps-continuation", "status": s2.status,
                       "objective": s2.objective, "iterations": s1.iterations + s2.iterations,
                       "wall_time": s1.wall_time + s2.wall_time})
        if s2.success:
            return s2
    return None


def _fmt(spec: OcpSpec) -> str:
    tf = f"t_f = {spec.tf:g} s" if spec.tf is not None else f"t_f <= {spec.tf_max:g} s"
    return f"{tf}, q0 = {math.degrees(spec.q0):.4g} deg"


def optimize(model: CasadiModel, spec: OcpSpec, params=None, ocp: Ocp | None = None,
             baseline: Solution | None = None, previous: Solution | None = None,
             n_starts: int = 12) -> Solution:
    """Globalized solve of one problem.

    Parameters
    ----------
    model, spec : the problem.
    params : array or mapping, optional
        Parameter vector or overrides by name.
    ocp : Ocp, optional
        A built OCP with `spec`'s structure (reused across calls).
    baseline : Solution, optional
        Solution of a suffix of the sequence (e.g. SEA-only) at the same
        t_f / q0: embedded as a start and used as the floor.
    previous : Solution, optional
        Neighbouring sweep point (shorter t_f, or another q0) for continuation.
    n_starts : int
        Number of rollout starts (fewer are used when continuation applies).

    Examples
    --------
    >>> sol = optimize(model, OcpSpec(("BRK", "SEA"), tf=1.0))   # doctest: +SKIP
    >>> round(sol.objective, 2)                                 # doctest: +SKIP
    5.89
    """
    from testbed.optimal.ocp import build_ocp

    ocp = ocp if ocp is not None else build_ocp(model, spec)
    p = ocp.params(params)
    x0 = initial_state(model, spec.q0)
    starts: list[Start] = []
    floor, floor_start = None, None
    if previous is not None:
        if spec.tf is not None and previous.spec.tf is not None and previous.spec.tf <= spec.tf \
                and previous.spec.q0 == spec.q0 and rest_holding(model, previous.phases[0].mode, p, x0):
            ph = prepend_rest(previous.phases, spec.tf - previous.tf)
            if len(ph) == len(spec.sequence):
                starts.append(Start("continuation-tf", ph))
                floor, floor_start = previous.objective, starts[-1]
        else:
            starts.append(Start("continuation", previous.phases))
    if baseline is not None:
        ph = embed(baseline.phases, spec.sequence)
        if ph is not None:
            starts.append(Start("embedding", ph))
            if floor is None or baseline.objective > floor:
                floor, floor_start = baseline.objective, starts[-1]
    # with a continuation start the rollouts only need to cover other structures
    n_roll = n_starts if not starts else max(min(n_starts, 4), n_starts // 2)
    starts.extend(rollout_starts(model, p, spec, n_max=n_roll))
    return solve_point(ocp, p, spec, starts, floor=floor, floor_start=floor_start)

