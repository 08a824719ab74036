"""Find a mode sequence without enumerating: partial outer convexification, then rounding.

Method (Sager, Bock & Reinelt, "Direct methods with maximal lower bound for
mixed-integer optimal control problems", Math. Program. 118, 2009; Sager,
"Numerical methods for mixed-integer optimal control problems", 2005):

1. On a fixed grid of N intervals each mode p gets a weight w_kp in [0, 1]
   with sum_p w_kp = 1, and the dynamics become the convex combination
   ``x' = sum_p w_kp (f_p(x, u) + (g_p(x) - x) / tau_c)``.  The second term is
   our addition for switched-*impulsive* systems: the plastic impact map g_p,
   spread over the short time tau_c, pulls the velocities onto mode p's
   constraint manifold, so an engaged clutch or brake acts at once instead of
   being ignored by the relaxation.
2. The relaxed NLP maximizes the final link velocity; a penalty
   ``rho * sum w (1 - w)`` is raised in a short continuation so the weights
   become (nearly) integral.
3. Rounding: each interval takes its largest weight; runs of the same mode are
   the relaxed optimum tends to chatter between modes (each re-engagement is
   an impact the relaxation can exploit), so instead of a plain argmax we take,
   for each phase count K <= `max_phases`, the K-phase labelling closest to the
   weights in L1 (dynamic programming, `segmentations`).
4. Each distinct rounded sequence is re-solved exactly by the multi-phase OCP
   (`testbed.optimal.globalize.optimize`), and the best is returned.  The relaxed
   value is an optimistic estimate, not a bound (the spread impacts and
   chattering make it loose).

Integration is RK4 with `substeps` steps per interval (multiple shooting).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from testbed.errors import RequestError, SolverError, solver_error
from testbed.model import BodyInfo, CasadiModel, MotorSource
from testbed.naming import sequence_id
from testbed.optimal.globalize import optimize
from testbed.optimal.launch import check_model, make_spec
from testbed.optimal.parallel import interruptible
from testbed.optimal.problem import (ProblemData, real_number, check_angle, check_count, check_horizon, launch_refusal,
                                     problem_data, split_outputs)
from testbed.optimal.transcription import pin_linear_solver_threads


@dataclass
class RelaxedResult:
    sequence: tuple[str, ...]  # rounded
    durations: list[float]  # of the rounded phases (relaxation grid)
    relaxed_objective: float  # value of the relaxed problem
    weights: np.ndarray  # (N, n_modes)
    grid: np.ndarray  # interval start times
    status: str
    wall_time: float
    exact: object | None = None  # Solution of the re-solved rounded sequence
    info: dict = field(default_factory=dict)

    @property
    def objective(self) -> float | None:
        return None if self.exact is None else self.exact.objective


def relaxed_sequence(
    model: CasadiModel,
    tf: float | None = None,
    q0: float = 0.0,
    tf_max: float = 0.5,
    params=None,
    intervals: int = 30,
    substeps: int = 3,
    tau_c: float | None = None,
    rho: tuple[float, ...] = (0.0, 1.0, 10.0),
    max_phases: int = 3,
    resolve: bool = True,
) -> RelaxedResult:
    """Relaxed (convexified) OCP, rounded to a mode sequence and re-solved exactly.

    The steps: `relaxed_problem` (the NLP, its bounds from `ProblemData`),
    `_solve_relaxed` (starts, then the penalty continuation), rounding by
    `segmentations`, `_resolve_roundings` (the exact multi-phase OCP).

    Examples
    --------
    >>> import testbed                                           # doctest: +SKIP
    >>> m = testbed.compile_file("configs/bsa.tb", params="calibrated")  # doctest: +SKIP
    >>> relaxed_sequence(m, tf=1.0).sequence                     # doctest: +SKIP
    ('STG', 'SEA')
    """
    check_model(model, "relaxed_sequence")  # a .tb path had been an AttributeError
    if tf is not None:
        check_horizon(tf, "t_f")
    else:  # tf_max = 0 had run Ipopt into NaNs
        check_horizon(tf_max, "t_f max")
    check_angle(q0, "relaxed_sequence: q0")
    check_count(intervals, "intervals")  # 0 had been a ZeroDivisionError
    check_count(substeps, "substeps")
    check_count(max_phases, "max_phases")
    if tau_c is not None and not (real_number(tau_c) and math.isfinite(tau_c) and tau_c > 0):
        raise RequestError(f"tau_c must be a positive time in s, got {tau_c!r}")
    # "abc" had been a CasADi NotImplementedError, a bare 10.0 a TypeError
    weights = () if isinstance(rho, (str, bytes)) or not hasattr(rho, "__iter__") else tuple(rho)
    if not weights or not all(real_number(r) and math.isfinite(r) and r >= 0 for r in weights):
        raise RequestError(f"relaxed_sequence: rho must be the penalty weights of the continuation, finite "
                           f"numbers >= 0 in the order they are applied, e.g. (0.0, 1.0, 10.0), got {rho!r}")
    rho = tuple(float(r) for r in weights)
    if not isinstance(resolve, (bool, np.bool_)):
        raise RequestError(f"relaxed_sequence: resolve must be True or False, got {resolve!r}")
    t_start = time.perf_counter()
    data = problem_data(model, params, q0=q0)
    rp = relaxed_problem(model, data, tf=tf, tf_max=tf_max, intervals=intervals, substeps=substeps, tau_c=tau_c)
    sol_w, status, attempts = _solve_relaxed(rp, rho)
    N, nx, nm, vi = rp.intervals, model.nx, len(rp.modes), data.vidx
    relaxed_obj = float(data.direction * sol_w[N * nx + vi])
    Wsol = sol_w[nx * (N + 1) + N: nx * (N + 1) + N + nm * N].reshape((nm, N), order="F").T
    T_sol = float(sol_w[-1]) if rp.free_tf else rp.horizon
    grid = np.linspace(0, T_sol, N + 1)[:N]
    segs = segmentations(Wsol, rp.modes, T_sol / N, max_phases, model)
    # also the closest roundings that end in a mode driving the link (how launches end)
    segs += [sg for sg in segmentations(Wsol, rp.modes, T_sol / N, max_phases, model, last_driven=True)
             if sg[0] not in {x[0] for x in segs}]
    if not segs:
        raise SolverError("relaxed problem: no rounding ends in a mode that can launch the link", status=status)
    seq, durs, _ = min(segs, key=lambda s: s[2])
    result = RelaxedResult(seq, durs, relaxed_obj, Wsol, grid, status, time.perf_counter() - t_start)
    result.info["segmentations"] = segs
    result.info["attempts"] = attempts
    result.info["X"] = sol_w[: nx * (N + 1)].reshape((nx, N + 1), order="F").T
    result.info["U"] = sol_w[nx * (N + 1): nx * (N + 1) + N]
    if resolve:
        _resolve_roundings(model, data, result, segs, tf, q0, tf_max)
        result.wall_time = time.perf_counter() - t_start
    return result


@dataclass
class RelaxedProblem:
    """The relaxed NLP of one problem: solver, bounds, the RK4 step, the grid."""

    solver: ca.Function
    step: ca.Function
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    modes: list
    intervals: int
    horizon: float
    free_tf: bool
    data: ProblemData


def relaxed_problem(model: CasadiModel, data: ProblemData, tf: float | None = None, tf_max: float = 0.5,
                    intervals: int = 30, substeps: int = 3, tau_c: float | None = None) -> RelaxedProblem:
    """The relaxed NLP; every bound comes from `data` (so ``params`` overrides reach it)."""
    p, x0 = data.p, data.x0
    modes = list(model.mode_names)
    nm, nx = len(modes), model.nx
    N = intervals
    free_tf = tf is None
    horizon = tf_max if free_tf else tf
    h_nom = horizon / N
    # resolve the stiffest spring: RK4 steps with omega*dt <= 0.5
    omega = _fastest_spring(model, p)
    if omega > 0:
        substeps = max(substeps, int(math.ceil(h_nom * omega / 0.5)))
    tau_c = tau_c if tau_c is not None else max(2 * h_nom / substeps, 1e-3)
    step = _relaxed_step(model, modes, tau_c, substeps)
    out = model.functions["outputs"]

    X = ca.SX.sym("X", nx, N + 1)
    U = ca.SX.sym("U", N)
    W = ca.SX.sym("W", nm, N)
    T = ca.SX.sym("T") if free_tf else None
    h = (T / N) if free_tf else h_nom
    rho_p = ca.SX.sym("rho")
    g, lbg, ubg = [], [], []
    g.append(X[:, 0] - x0)
    lbg += [0.0] * nx
    ubg += [0.0] * nx
    step_map = step.map(N)
    Xn = step_map(X[:, :N], U.T, W, ca.repmat(p, 1, N), ca.repmat(h, 1, N) if free_tf else h)
    g.append(ca.vec(Xn - X[:, 1:]))
    lbg += [0.0] * (nx * N)
    ubg += [0.0] * (nx * N)
    g.append(ca.sum1(W).T - 1)
    lbg += [0.0] * N
    ubg += [0.0] * N
    # spring bounds at the nodes (one row per limit; a linear spring's phi row carries both)
    for k in range(1, N + 1):
        phi, tau_s, _, _ = split_outputs(model, out(X[:, k], 0, p))
        for s_idx, sb in enumerate(data.springs):
            for expr, lim in ((phi[s_idx], sb.phi), (tau_s[s_idx], sb.tau)):
                if math.isfinite(lim):
                    g.append(expr)
                    lbg.append(-lim)
                    ubg.append(lim)
    # a mode that holds the motor enters the mixture with u = 0 (see rhs), so the motor moves
    # at (1 - sum of those weights) * u: no bilinear w*u = 0 constraints (they degenerate Ipopt)
    value = data.objective_expr(X[:, N])
    obj = -data.direction * value + rho_p * ca.sum1(ca.sum2(W * (1 - W))) / N
    wv = ca.vertcat(*([ca.vec(X), U, ca.vec(W)] + ([T] if free_tf else [])))
    nlp = {"x": wv, "f": obj, "g": ca.vertcat(*g), "p": rho_p}
    pin_linear_solver_threads()
    solver = ca.nlpsol(
        "relaxed", "ipopt", nlp,
        # sb: no Ipopt banner (on stdout, it had come before `search --method relaxed --json`'s JSON)
        {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.max_iter": 3000, "ipopt.tol": 1e-6,
         "ipopt.mumps_scaling": 0, "ipopt.mumps_permuting_scaling": 0},
    )
    umax = data.u_max
    lbx_X = np.full((nx, N + 1), -np.inf)
    ubx_X = np.full((nx, N + 1), np.inf)
    for si, lim in data.state_bounds.items():  # theta, and theta_dot of a torque-source motor
        lbx_X[si, :], ubx_X[si, :] = -lim, lim
    lbw = np.concatenate([lbx_X.ravel(order="F"), np.full(N, -umax), np.zeros(nm * N)]
                         + ([np.array([0.05 * horizon])] if free_tf else []))
    ubw = np.concatenate([ubx_X.ravel(order="F"), np.full(N, umax), np.ones(nm * N)]
                         + ([np.array([horizon])] if free_tf else []))
    return RelaxedProblem(solver, step, lbw, ubw, np.array(lbg), np.array(ubg), modes, N, horizon, free_tf, data)


def _relaxed_step(model: CasadiModel, modes: list, tau_c: float, substeps: int) -> ca.Function:
    """One RK4 interval of the convexified dynamics (impact maps spread over `tau_c`)."""
    nm, nx = len(modes), model.nx
    xs, us, ws, ps = ca.SX.sym("x", nx), ca.SX.sym("u"), ca.SX.sym("w", nm), ca.SX.sym("p", model.n_params)
    rhs = 0
    for k, m in enumerate(modes):
        uk = 0 if model.mode(m).motor_locked else us
        rhs = rhs + ws[k] * (model.f(m)(xs, uk, ps) + (model.g(m)(xs, ps) - xs) / tau_c)
    dyn = ca.Function("relaxed", [xs, us, ws, ps], [rhs])
    hs = ca.SX.sym("h")
    xk = xs
    for _ in range(substeps):
        dt = hs / substeps
        k1 = dyn(xk, us, ws, ps)
        k2 = dyn(xk + dt / 2 * k1, us, ws, ps)
        k3 = dyn(xk + dt / 2 * k2, us, ws, ps)
        k4 = dyn(xk + dt * k3, us, ws, ps)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("step", [xs, us, ws, ps, hs], [xk])


def _guess(rp: RelaxedProblem, kind: int) -> np.ndarray:
    """Starts 0-3: the uniform mixture of modes under four pumping commands;
    then one start per link-driven mode, all weight on it (a real trajectory)."""
    model, data = rp.data.model, rp.data
    nm, nx, N, H = len(rp.modes), model.nx, rp.intervals, rp.horizon
    driven = [j for j, m in enumerate(rp.modes) if model.mode(m).link_driven]
    tgrid = np.linspace(0, H, N + 1)
    amp = 0.5 * data.u_max if np.isfinite(data.u_max) else 1.0
    freq = (1.0, 1.0, 2.0, 0.5)[kind % 4]
    sign = 1.0 if kind % 2 == 0 else -1.0
    u_guess = sign * amp * np.sin(2 * math.pi * freq * tgrid[:N] / H)
    w_guess = np.full((nm, N), 1.0 / nm)
    if kind >= 4:
        w_guess = np.zeros((nm, N))
        w_guess[driven[kind - 4], :] = 1.0
    x_guess = np.zeros((nx, N + 1))
    x_guess[:, 0] = data.x0
    for k in range(N):  # dynamically consistent guess: simulate the mixture
        x_guess[:, k + 1] = rp.step(x_guess[:, k], u_guess[k], w_guess[:, k], data.p, H / N).full().ravel()
        if not np.all(np.isfinite(x_guess[:, k + 1])):
            x_guess[:, k + 1:] = x_guess[:, [k]]
            break
    return np.concatenate([x_guess.ravel(order="F"), u_guess, w_guess.ravel(order="F")]
                          + ([np.array([H])] if rp.free_tf else []))


def _solve_relaxed(rp: RelaxedProblem, rho: tuple[float, ...]) -> tuple[np.ndarray, str, list]:
    """A few starts for the unpenalized relaxation, then the penalty continuation
    (a failed stage keeps the previous weights)."""
    def run(w_init, r):
        with interruptible():
            res = rp.solver(x0=w_init, lbx=rp.lbw, ubx=rp.ubw, lbg=rp.lbg, ubg=rp.ubg, p=r)
        st = rp.solver.stats()
        ok = st["success"] or st["return_status"] == "Solved_To_Acceptable_Level"
        return ok, st["return_status"], np.array(res["x"]).ravel()

    n_driven = sum(rp.data.model.mode(m).link_driven for m in rp.modes)
    attempts, sol_w, status = [], None, None
    for kind in range(4 + n_driven):
        ok, status, w_sol = run(_guess(rp, kind), rho[0])
        attempts.append(status)
        if ok:
            sol_w = w_sol
            break
    if sol_w is None:
        raise solver_error(attempts[-1], f"relaxed problem failed from every start: {', '.join(attempts)}")
    for r in rho[1:]:
        ok, st_r, w_sol = run(sol_w, r)
        if not ok:
            attempts.append(f"rho={r:g}: {st_r}")
            break
        sol_w, status = w_sol, st_r
    return sol_w, status, attempts


def _resolve_roundings(model, data, result: RelaxedResult, segs, tf, q0, tf_max) -> None:
    """Re-solve each distinct rounding (one per phase count) exactly; keep the best in `result`."""
    tried = {}
    for cand, _, _ in segs:
        if cand in tried or launch_refusal(model, cand, q0):
            continue
        spec = (make_spec(cand, tf=tf, q0=q0, model=model, params=data.p) if tf is not None
                else make_spec(cand, tf_max=tf_max, q0=q0, model=model, params=data.p))
        try:
            tried[cand] = optimize(model, spec, params=data.p)
        except SolverError as exc:
            result.info.setdefault("failed", {})[cand] = exc.status
    if not tried:
        raise SolverError("every rounded sequence failed to solve exactly", status="rounding_failed")
    best = max(tried.values(), key=lambda sol: sol.objective)
    result.sequence, result.exact = best.spec.sequence, best
    result.durations = list(best.durations)
    result.info["resolved"] = {sequence_id(k): v.objective for k, v in tried.items()}


def _body_inertia(body: BodyInfo, val: dict[str, float]) -> float:
    """The body's inertia at the parameter values `val`, from its ``inertia_expr``.

    A rotor-side part seen through a gear reads ``M.M*M.gear^2`` (the torque-source
    motor body), so its reflected inertia, not the bare ``M.M``, counts; a term that
    is not ``part`` or ``part*gear^2`` falls back to the model's own value.

    >>> b = BodyInfo("m", "theta", ("M.M", "S.S_i"), 0.0, "M.M*M.gear^2 + S.S_i")
    >>> _body_inertia(b, {"M.M": 1e-6, "M.gear": 100.0, "S.S_i": 1e-3})
    0.011
    """
    total = 0.0
    for term in body.inertia_expr.split(" + "):
        if term == "0":  # a body without parts
            continue
        part, star, gear = term.partition("*")
        if not star and part in val:
            total += val[part]
        elif star and gear.endswith("^2") and part in val and gear[:-2] in val:
            total += val[part] * val[gear[:-2]] ** 2
        else:
            return body.inertia
    return total


def _fastest_spring(model: CasadiModel, p: np.ndarray) -> float:
    """Largest sqrt(K / J) over the springs and the moving bodies at their ends [rad/s].

    J is each body's inertia at `p`, the torque-source motor's rotor reflected through its gear.
    """
    val = dict(zip(model.param_names, (float(v) for v in np.asarray(p).ravel())))
    inertia = {b.name: _body_inertia(b, val) for b in model.bodies}
    fastest = 0.0
    for spring in model.springs:
        ends = [b for b in (spring.input_body, spring.output_body)
                if b != "m" or model.motor_source == MotorSource.TORQUE]
        stiffness = val.get(f"{spring.name}.K")
        if stiffness and ends:
            fastest = max(fastest, math.sqrt(stiffness / max(min(inertia[b] for b in ends), 1e-12)))
    return fastest


def segmentations(W: np.ndarray, modes: list[str], h: float, max_phases: int,
                  model: CasadiModel, last_driven: bool = False) -> list[tuple[tuple[str, ...], list[float], float]]:
    """Best piecewise-constant rounding of the weights with K = 1..max_phases phases.

    For each K, dynamic programming finds the labelling with at most K runs
    (neighbouring runs differ) that minimizes the L1 rounding error
    ``sum_k (1 - W[k, label_k])``; a last phase that holds the link is not
    allowed (it cannot launch), and with `last_driven` the last phase must be a
    mode in which the motor drives the link.  Returns (sequence, durations, error) per K.
    """
    N, nm = W.shape
    cost = 1.0 - W  # (N, nm)
    csum = np.vstack([np.zeros(nm), np.cumsum(cost, axis=0)])
    allowed_last = [(model.mode(m).link_driven if last_driven else not model.mode(m).link_held) for m in modes]
    INF = float("inf")
    # best[K][j][m]: min error labelling intervals [0, j) in K runs, last run mode m
    best = np.full((max_phases + 1, N + 1, nm), INF)
    back = {}
    for j in range(1, N + 1):
        for m in range(nm):
            best[1][j][m] = csum[j][m]
            back[(1, j, m)] = (0, None)
    for K in range(2, max_phases + 1):
        for j in range(K, N + 1):
            for m in range(nm):
                for i in range(K - 1, j):
                    seg = csum[j][m] - csum[i][m]
                    for mp in range(nm):
                        if mp == m:
                            continue
                        val = best[K - 1][i][mp] + seg
                        if val < best[K][j][m]:
                            best[K][j][m] = val
                            back[(K, j, m)] = (i, mp)
    out = []
    for K in range(1, max_phases + 1):
        cands = [(best[K][N][m], m) for m in range(nm) if allowed_last[m] and best[K][N][m] < INF]
        if not cands:
            continue
        err, m = min(cands)
        runs, j, k = [], N, K
        while k >= 1:
            i, mp = back[(k, j, m)]
            runs.append((modes[m], (j - i) * h))
            j, m, k = i, mp, k - 1
        runs.reverse()
        out.append((tuple(r[0] for r in runs), [r[1] for r in runs], float(err)))
    return out
