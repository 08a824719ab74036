"""The paper's two launch experiments (Sec. IV-B/C) and `reproduce`.

* ``tf``: start at rest at xi = 0, fixed t_f in 0.1 ... 1.0 s, BRK->SEA vs SEA-only.
* ``q0``: start at rest with the link at q0 = 10 ... 50 deg, free t_f <= 0.5 s,
  maximize the speed in the direction the link falls, STG->SEA vs SEA-only.

"SEA-only" is the same BSA hardware used in SEA mode only (as in the paper),
so the consistency rules hold exactly: BSA >= SEA and BSA(t_f) non-decreasing.
The separate M-S-L actuator (configs/sea.tb, lighter) is reported for reference.

`reproduce` uses both cores with two balanced worker processes, each compiling
the model and building each OCP once: worker A sweeps BRK->SEA over t_f;
worker B sweeps SEA over t_f, then SEA and STG->SEA (with SEA embedded) over
q0.  `repair` then embeds the SEA solutions into any BRK->SEA point below them
(in practice none is).  Every sweep uses continuation (`sweep`).

Entry points: `solve_launch` (one problem), `sweep` / `sweep_with_baseline`
(a range), `reproduce` (the paper's table and figures).
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from testbed.errors import RequestError, SolverError
from testbed.globalize import optimize
from testbed.model import CasadiModel
from testbed.ocp import Collocation, Ocp, OcpSpec, Solution, build_ocp

#: the paper's reported values (hardware, Sec. IV)
PAPER = {
    "tf=1 BSA [rad/s]": 6.11,
    "tf=1 SEA [rad/s]": 5.58,
    "q0=30deg BSA [rad/s]": 4.88,
    "q0=30deg SEA [rad/s]": 3.44,
    "q0=30deg switch [s]": 0.126,
}

DEFAULT_CONFIG = str(Path(__file__).resolve().parent.parent / "configs" / "bsa.tb")

TF_VALUES = tuple(np.round(np.arange(1, 11) * 0.1, 10))
Q0_VALUES_DEG = (10.0, 20.0, 30.0, 40.0, 50.0)


def default_collocation(sequence: Sequence[str], horizon: float) -> tuple[Collocation, ...]:
    """Radau degree 3; 10 intervals per leading phase, 40 per second (>= 20) in the last.

    The last phase carries the launch (bang-bang commands, friction at
    velocity reversals); 30 intervals over 1 s left collocation vs simulation
    at up to 1.1 % on some local optima, 40 keep it near 0.1 %.
    """
    last = Collocation("radau", 3, max(20, int(math.ceil(40 * horizon))))
    return tuple([Collocation("radau", 3, 10)] * (len(sequence) - 1) + [last])


def make_spec(sequence: Sequence[str], tf: float | None = None, tf_max: float | None = None,
              q0: float = 0.0, direction: int | None = None,
              collocation: Collocation | tuple | None = None, horizon: float | None = None) -> OcpSpec:
    """An `OcpSpec` with the default collocation for its horizon.

    `horizon` fixes the grid for a whole sweep (so one solver serves it).
    """
    if tf is not None and tf <= 0:
        raise RequestError(f"t_f must be positive, got {tf:g} s")
    H = horizon if horizon is not None else (tf if tf is not None else tf_max)
    if H is None or H <= 0:
        raise RequestError("give a positive t_f or t_f max")
    col = collocation if collocation is not None else default_collocation(sequence, H)
    return OcpSpec(tuple(sequence), tf=tf, tf_max=tf_max, q0=q0, direction=direction, collocation=col)


def _source_of(model: CasadiModel) -> str | None:
    """The model's .tb file if a worker can recompile it from there."""
    src = Path(str(model.source))
    return str(src) if src.is_file() and "parameter_set" in model.options else None


def ocp_params(model: CasadiModel, params) -> np.ndarray:
    """Parameter vector from an array or overrides by name."""
    if isinstance(params, dict):
        return model.p0(**params)
    return np.asarray(params, dtype=float)


def _optimize_task(args):
    """Worker: globalized solve of one spec (None if no start converged)."""
    source, params_name, spec, pv, n_starts = args
    model = load_model(source, params_name)
    try:
        return optimize(model, spec, params=pv, n_starts=n_starts)
    except SolverError:
        return None


def solve_launch(model: CasadiModel, spec: OcpSpec, params=None, n_starts: int = 12,
                 check: bool = True, replay: bool = False, ocp: Ocp | None = None,
                 workers: int = 1) -> Solution:
    """Globalized solve of one launch problem, verified by forward simulation.

    The single-problem entry point of the API and of ``testbed solve``.  For a
    multi-phase sequence the suffix sequence (e.g. SEA-only for BRK->SEA) is
    solved first and embedded, so the result is never below it.

    Parameters
    ----------
    model : CasadiModel
    spec : OcpSpec
    params : array or mapping, optional
    n_starts : int
        Rollout starts per problem (see `testbed.globalize`).
    check : bool
        Simulate and store ``info["simulation"]`` (mismatch of v(t_f)).
    replay : bool
        Also replay with hysteresis and uncompensated delays (``info["replay"]``).
    workers : int
        1 (default): everything in this process; 2: the suffix baseline runs
        in a second process (needs a model compiled from a file).  Measured
        no faster on the shared 2-core machine (process start, recompiling),
        so it is opt-in.

    Raises
    ------
    SolverError
        No start converged.

    Examples
    --------
    >>> from testbed import compile_file
    >>> model = compile_file("configs/bsa.tb", params="calibrated")   # doctest: +SKIP
    >>> sol = solve_launch(model, make_spec(("BRK", "SEA"), tf=1.0))  # doctest: +SKIP
    """
    from testbed.simulate import replay as _replay
    from testbed.simulate import verify

    baseline, sol = None, None
    if len(spec.sequence) > 1:
        sub = OcpSpec((spec.sequence[-1],), tf=spec.tf, tf_max=spec.tf_max, tf_min=spec.tf_min, q0=spec.q0,
                      direction=spec.direction, body=spec.body, collocation=spec.collocation[-1:],
                      ipopt=spec.ipopt)
        source = _source_of(model)
        if workers > 1 and source is not None:
            # the baseline on the second core while this one runs the sequence's own starts
            with ProcessPoolExecutor(max_workers=1) as pool:
                fut = pool.submit(_optimize_task, (source, model.options.get("parameter_set"), sub,
                                                   None if params is None else ocp_params(model, params), n_starts))
                try:
                    sol = optimize(model, spec, params=params, ocp=ocp, n_starts=n_starts)
                except SolverError:
                    sol = None
                baseline = fut.result()
            if baseline is not None and (sol is None or sol.objective < baseline.objective - 1e-6):
                fixed = optimize(model, spec, params=params, ocp=ocp, baseline=baseline, n_starts=0)
                if sol is None or fixed.objective > sol.objective:
                    fixed.info["starts"] = (sol.info.get("starts", []) if sol else []) + fixed.info["starts"]
                    sol = fixed
        else:
            try:
                baseline = optimize(model, sub, params=params, n_starts=n_starts)
            except SolverError:
                baseline = None
    if sol is None:
        sol = optimize(model, spec, params=params, ocp=ocp, baseline=baseline, n_starts=n_starts)
    if baseline is not None:
        sol.info["baseline"] = {"sequence": list(baseline.sequence), "objective": baseline.objective}
    if check:
        from testbed.audit import energy_audit

        sol.info["simulation"] = verify(model, sol)
        sol.info["energy"] = energy_audit(model, sol)
    if replay:
        sol.info["replay"] = _replay(model, sol)
    return sol


@dataclass
class SweepResult:
    """Solutions of one sequence over a sweep (``kind`` "tf" or "q0")."""

    kind: str
    sequence: tuple
    values: list
    solutions: list
    wall_time: float = 0.0

    @property
    def objectives(self) -> list:
        return [s.objective for s in self.solutions]


def load_model(source, params: str | None) -> CasadiModel:
    """A model from a .tb path or a zero-argument factory (picklable for workers)."""
    if isinstance(source, CasadiModel):
        return source
    if callable(source):
        return source(params) if params is not None else source()
    from testbed import compile_file

    return compile_file(source, params=params)


def sweep(model: CasadiModel, sequence: Sequence[str], kind: str, values: Sequence[float],
          params=None, baseline: SweepResult | None = None, tf_max: float = 0.5,
          progress: Callable[[int, int, Solution], None] | None = None,
          ocp: Ocp | None = None, n_starts: int | None = None) -> SweepResult:
    """Solve `sequence` along a sweep with continuation (sequential, one OCP).

    Parameters
    ----------
    kind : {"tf", "q0"}
        ``tf``: fixed final times (values in s), start at rest at 0;
        ``q0``: initial link angles (values in rad), free t_f <= `tf_max`.
    baseline : SweepResult, optional
        Solutions of a suffix sequence at the same values, embedded as starts.
    n_starts : int, optional
        Rollout starts per point (default 8 for t_f, 16 for the cheaper
        free-t_f q0 problems).

    Examples
    --------
    >>> res = sweep(model, ("SEA",), "tf", [0.5, 1.0])   # doctest: +SKIP
    """
    if kind not in ("tf", "q0"):
        raise RequestError(f"unknown sweep kind {kind!r}; use 'tf' or 'q0'")
    values = list(values)
    if n_starts is None:
        n_starts = 8 if kind == "tf" else 16
    order = np.argsort(values, kind="stable") if kind == "tf" else np.argsort(np.abs(values), kind="stable")
    H = max(values) if kind == "tf" else tf_max
    base = make_spec(sequence, tf=H, horizon=H) if kind == "tf" else make_spec(sequence, tf_max=tf_max)
    ocp = ocp if ocp is not None else build_ocp(model, base)
    t0 = time.perf_counter()
    sols: list = [None] * len(values)
    prev = None
    for n, i in enumerate(order):
        v = values[i]
        spec = (OcpSpec(base.sequence, tf=v, collocation=base.collocation) if kind == "tf"
                else OcpSpec(base.sequence, tf_max=tf_max, q0=v, collocation=base.collocation))
        b = baseline.solutions[baseline.values.index(v)] if baseline is not None and v in baseline.values else None
        sol = optimize(model, spec, params=params, ocp=ocp, baseline=b, previous=prev, n_starts=n_starts)
        sols[i] = sol
        prev = sol
        if progress is not None:
            progress(n + 1, len(values), sol)
    if kind == "q0" and len(values) > 1:
        # backward pass: a neighbour's optimum (larger |q0|) as one more start
        for a, b in zip(order[::-1][1:], order[::-1][:-1]):
            spec = sols[a].spec
            try:
                cand = ocp.solve(params, sols[b].phases, spec=spec)
            except SolverError:
                continue
            if cand.objective > sols[a].objective + 1e-6:
                cand.info = dict(sols[a].info)
                cand.info["starts"] = sols[a].info.get("starts", []) + [
                    {"start": "continuation-backward", "status": cand.status, "objective": cand.objective,
                     "iterations": cand.iterations, "wall_time": cand.wall_time}]
                sols[a] = cand
    return SweepResult(kind, tuple(sequence), values, sols, time.perf_counter() - t0)


def _sweeps_task(args) -> dict:
    """Worker: a chain of sweeps ``(name, sequence, kind, values, baseline name)``
    on one model, in order (a later sweep may embed an earlier one)."""
    source, params, chain, tf_max = args
    model = load_model(source, params)
    done: dict = {}
    for name, sequence, kind, values, base in chain:
        done[name] = sweep(model, sequence, kind, values, baseline=done.get(base), tf_max=tf_max)
    return done


def run_parallel(tasks: Sequence[tuple], workers: int = 2) -> list:
    """Run `_sweeps_task` jobs on `workers` processes (each builds its own solvers)."""
    if workers <= 1 or len(tasks) <= 1:
        return [_sweeps_task(t) for t in tasks]
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
        return list(pool.map(_sweeps_task, tasks))


def repair(model: CasadiModel, bsa: SweepResult, sea: SweepResult | None, params=None) -> SweepResult:
    """Enforce the consistency rules on a sweep solved without its baseline.

    Points where BSA < SEA are re-solved with the SEA solution embedded (and
    as the floor); along t_f, points below their predecessor are re-solved
    with the predecessor continued (rest prepended).  Both starts are feasible
    with the bound's value, so the rules then hold for true optima.
    """
    ocp = None
    order = np.argsort(bsa.values) if bsa.kind == "tf" else np.arange(len(bsa.values))
    prev = None
    for i in order:
        sol = bsa.solutions[i]
        s = sea.solutions[sea.values.index(bsa.values[i])] if sea is not None and bsa.values[i] in sea.values else None
        bad = (s is not None and sol.objective < s.objective - 1e-6) or (
            bsa.kind == "tf" and prev is not None and sol.objective < prev.objective - 1e-6)
        if bad:
            if ocp is None:
                ocp = build_ocp(model, dataclasses.replace(sol.spec))
            new = optimize(model, sol.spec, params=params, ocp=ocp, baseline=s,
                           previous=prev if bsa.kind == "tf" else None, n_starts=0)
            new.info["repaired_from"] = sol.objective
            if new.objective > sol.objective:
                bsa.solutions[i] = new
        prev = bsa.solutions[i]
    return bsa


def sweep_with_baseline(source, params, sequence: Sequence[str], kind: str, values: Sequence[float],
                        tf_max: float = 0.5, progress=None, workers: int = 2) -> list:
    """A user's sweep on both cores, consistent by construction.

    Multi-phase sequence: the main process sweeps `sequence` (with progress)
    while a worker sweeps its last mode alone (the baseline); then `repair`
    enforces sequence >= baseline and, along t_f, monotonicity.  Single mode:
    the two halves of the values are swept in parallel and joined by `repair`.

    Returns
    -------
    list of SweepResult
        ``[main]`` or ``[main, baseline]``.
    """
    values = list(values)
    sequence = tuple(sequence)
    model = load_model(source, params)
    if workers <= 1:
        base = sweep(model, sequence[-1:], kind, values, tf_max=tf_max) if len(sequence) > 1 else None
        main = sweep(model, sequence, kind, values, baseline=base, tf_max=tf_max, progress=progress)
        return [main] + ([base] if base is not None else [])
    with ProcessPoolExecutor(max_workers=1) as pool:
        if len(sequence) > 1:
            fut = pool.submit(_sweeps_task, (source, params, [("b", sequence[-1:], kind, values, None)], tf_max))
            main = sweep(model, sequence, kind, values, tf_max=tf_max, progress=progress)
            base = fut.result()["b"]
            return [repair(model, main, base), base]
        order = sorted(values) if kind == "tf" else sorted(values, key=abs)
        lo, hi = order[: (len(order) + 1) // 2], order[(len(order) + 1) // 2:]
        fut = pool.submit(_sweeps_task, (source, params, [("hi", sequence, kind, hi, None)], tf_max)) if hi else None
        a = sweep(model, sequence, kind, lo, tf_max=tf_max, progress=progress)
        b = fut.result()["hi"] if fut is not None else None
    sols = {v: s for r in (a, b) if r is not None for v, s in zip(r.values, r.solutions)}
    main = SweepResult(kind, sequence, values, [sols[v] for v in values], a.wall_time + (b.wall_time if b else 0.0))
    return [repair(model, main, None) if kind == "tf" else main]


@dataclass
class Reproduction:
    """What `reproduce` found: both experiments, a comparison table, files written."""

    params: str
    tf: tuple  # (bsa SweepResult, sea SweepResult)
    q0: tuple
    table: list  # rows: (quantity, paper, testbed)
    wall_time: float
    files: list = field(default_factory=list)
    checks: dict = field(default_factory=dict)

    def format_table(self) -> str:
        w = max(len(r[0]) for r in self.table)
        lines = [f"{'quantity':<{w}}  {'paper':>8}  {'testbed':>8}"]
        for name, paper, ours in self.table:
            ptxt = f"{paper:>8.3f}" if paper == paper else f"{'-':>8}"
            lines.append(f"{name:<{w}}  {ptxt}  {ours:>8.3f}")
        lines.append("consistency: " + ", ".join(f"{k}={'ok' if v else 'VIOLATED'}" for k, v in self.checks.items()))
        lines.append(f"wall time {self.wall_time:.1f} s (parameter set {self.params})")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        def sw(r):
            return {"values": list(map(float, r.values)), "objectives": list(map(float, r.objectives)),
                    "durations": [list(map(float, s.durations)) for s in r.solutions],
                    "wall_time": r.wall_time}
        return {"params": self.params,
                "table": [{"quantity": a, "paper": (b if b == b else None), "testbed": c} for a, b, c in self.table],
                "tf": {"BSA": sw(self.tf[0]), "SEA": sw(self.tf[1])},
                "q0_deg": {"BSA": sw(self.q0[0]), "SEA": sw(self.q0[1])},
                "checks": self.checks, "wall_time": self.wall_time, "files": [str(f) for f in self.files]}


def consistency(bsa: SweepResult, sea: SweepResult, tol: float = 1e-6) -> dict:
    """The rules any correct optimizer must satisfy on these sweeps."""
    ok_dom = all(b >= s - tol for b, s in zip(bsa.objectives, sea.objectives))
    out = {f"{bsa.kind}: BSA>=SEA": ok_dom}
    if bsa.kind == "tf":
        o = np.array(bsa.objectives)[np.argsort(bsa.values)]
        out["tf: BSA non-decreasing"] = bool(np.all(np.diff(o) >= -tol))
    return out


def reproduce(params: str = "calibrated", out: str | Path | None = None, source=DEFAULT_CONFIG,
              tf_values: Sequence[float] = TF_VALUES, q0_deg: Sequence[float] = Q0_VALUES_DEG,
              workers: int = 2) -> Reproduction:
    """Run both experiments for BSA and SEA; compare with the paper; write plots.

    Parameters
    ----------
    params : str
        Parameter set name (``paper`` or ``calibrated``).
    out : path, optional
        Folder for exp1_stat.png, exp2_stat.png, energy.png and reproduce.json.
    source : str or callable
        .tb path (default configs/bsa.tb) or model factory taking `params`.
    workers : int
        Processes (1 runs in-process).

    Examples
    --------
    >>> rep = reproduce("calibrated", out="results")    # doctest: +SKIP
    >>> print(rep.format_table())                       # doctest: +SKIP
    """
    t0 = time.perf_counter()
    q0 = [math.radians(v) for v in q0_deg]
    tf_values = list(tf_values)
    # balance two workers: BSA-tf alone; SEA-tf plus the whole q0 experiment.
    # BSA-tf then gets the SEA embeddings in `repair` (only where needed).
    tasks = [(source, params, [("bsa_tf", ("BRK", "SEA"), "tf", tf_values, None)], 0.5),
             (source, params, [("sea_tf", ("SEA",), "tf", tf_values, None),
                               ("sea_q0", ("SEA",), "q0", q0, None),
                               ("bsa_q0", ("STG", "SEA"), "q0", q0, "sea_q0")], 0.5)]
    msl = Path(str(source)).with_name("sea.tb") if isinstance(source, (str, Path)) else None
    if msl is not None and msl.is_file() and 1.0 in tf_values and any(abs(v - 30) < 1e-9 for v in q0_deg):
        # for reference: the separate M-S-L actuator (lighter: no brake/clutch hubs)
        tasks.append((str(msl), params, [("msl_tf", ("SEA",), "tf", [1.0], None),
                                         ("msl_q0", ("SEA",), "q0", [math.radians(30)], None)], 0.5))
    res: dict = {}
    for part in run_parallel(tasks, workers):
        res.update(part)
    tf_s, q_b, q_s = res["sea_tf"], res["bsa_q0"], res["sea_q0"]
    tf_b = res["bsa_tf"]
    if not all(consistency(tf_b, tf_s).values()):
        tf_b = repair(load_model(source, params), tf_b, tf_s)

    def at(r, v):
        i = int(np.argmin(np.abs(np.array(r.values) - v)))
        return r.solutions[i]

    table = []
    if any(abs(v - 1.0) < 1e-9 for v in tf_values):
        table += [("tf=1 BSA [rad/s]", PAPER["tf=1 BSA [rad/s]"], at(tf_b, 1.0).objective),
                  ("tf=1 SEA [rad/s]", PAPER["tf=1 SEA [rad/s]"], at(tf_s, 1.0).objective)]
    if any(abs(v - 30.0) < 1e-9 for v in q0_deg):
        s30 = at(q_b, math.radians(30))
        table += [("q0=30deg BSA [rad/s]", PAPER["q0=30deg BSA [rad/s]"], s30.objective),
                  ("q0=30deg SEA [rad/s]", PAPER["q0=30deg SEA [rad/s]"], at(q_s, math.radians(30)).objective),
                  ("q0=30deg switch [s]", PAPER["q0=30deg switch [s]"], s30.durations[0])]
    if "msl_tf" in res:
        table += [("tf=1 M-S-L (sea.tb) [rad/s]", float("nan"), res["msl_tf"].objectives[0]),
                  ("q0=30deg M-S-L (sea.tb) [rad/s]", float("nan"), res["msl_q0"].objectives[0])]
    checks = {**consistency(tf_b, tf_s), **consistency(q_b, q_s)}
    rep = Reproduction(params, (tf_b, tf_s), (q_b, q_s), table, time.perf_counter() - t0, checks=checks)
    if out is not None:
        from testbed.solution import write_reproduction

        rep.files = write_reproduction(rep, out, model=load_model(source, params))
    rep.wall_time = time.perf_counter() - t0
    return rep
