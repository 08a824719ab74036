"""Sweeps over t_f or q0 with continuation, on one or two processes.

`sweep` solves one sequence along a range (each point warm-started from its
neighbour, a rest phase prepended); `sweep_with_baseline` runs a sequence and
its suffix on both cores and `repair`s the consistency rules; `run_parallel`
spreads chains of sweeps over worker processes.
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from testbed.errors import RequestError, SolverError
from testbed.model import CasadiModel, load_model
from testbed.optimal.globalize import optimize
from testbed.optimal.launch import DEFAULT_TF_MAX, make_spec
from testbed.optimal.ocp import Ocp, Solution, build_ocp
from testbed.optimal.problem import OcpSpec, launch_refusal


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


def model_from_source(source, params: str | None) -> CasadiModel:
    """A model from a saved model folder, a .tb path or a factory taking `params`
    (all picklable, for workers).  Workers get the folder of `CasadiModel.saved_copy`."""
    if isinstance(source, CasadiModel):
        return source
    if callable(source):
        return source(params) if params is not None else source()
    if (Path(str(source)) / "model.json").is_file():
        return load_model(source)
    from testbed.model_cache import compile_cached  # a .tb path given by the user

    return compile_cached(source, params=params)


def sweep(model: CasadiModel, sequence: Sequence[str], kind: str, values: Sequence[float],
          params=None, baseline: SweepResult | None = None, tf_max: float = DEFAULT_TF_MAX,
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
    >>> import testbed                                             # doctest: +SKIP
    >>> model = testbed.compile_text("M-S-L\\nL: Link(a = rigid)")  # doctest: +SKIP
    >>> res = sweep(model, ("SEA",), "tf", [0.5, 1.0])             # doctest: +SKIP
    >>> res.objectives[1] > res.objectives[0]                      # doctest: +SKIP
    True
    """
    if kind not in ("tf", "q0"):
        raise RequestError(f"unknown sweep kind {kind!r}; use 'tf' or 'q0'")
    values = list(values)
    if n_starts is None:
        n_starts = 8 if kind == "tf" else 16
    order = np.argsort(values, kind="stable") if kind == "tf" else np.argsort(np.abs(values), kind="stable")
    H = max(values) if kind == "tf" else tf_max
    base = (make_spec(sequence, tf=H, horizon=H, model=model, params=params) if kind == "tf"
            else make_spec(sequence, tf_max=tf_max, model=model, params=params))
    ocp = ocp if ocp is not None else build_ocp(model, base)
    t0 = time.perf_counter()
    sols: list = [None] * len(values)
    prev = None
    for n, i in enumerate(order):
        v = values[i]
        # the base's grid, Ipopt options and screening, this point's t_f or q0
        spec = dataclasses.replace(base, tf=v) if kind == "tf" else dataclasses.replace(base, q0=v)
        b = baseline.solutions[baseline.values.index(v)] if baseline is not None and v in baseline.values else None
        # the suffix is the `baseline` sweep (or `repair` against it), not re-solved at every point
        sol = optimize(model, spec, params=params, ocp=ocp, baseline=b, previous=prev, n_starts=n_starts,
                       suffixes=False)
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
    model = model_from_source(source, params)
    done: dict = {}
    for name, sequence, kind, values, base in chain:
        done[name] = sweep(model, sequence, kind, values, baseline=done.get(base), tf_max=tf_max)
    return done


def run_parallel(tasks: Sequence[tuple], workers: int = 2,
                 while_waiting: Callable[[], None] | None = None) -> list:
    """Run `_sweeps_task` jobs on `workers` processes (each builds its own solvers);
    `while_waiting` runs here once they are under way (in a row without workers)."""
    if workers <= 1 or len(tasks) <= 1:
        results = [_sweeps_task(t) for t in tasks]
        if while_waiting is not None:
            while_waiting()
        return results
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
        results = pool.map(_sweeps_task, tasks)  # submitted: the workers are forked by now
        if while_waiting is not None:
            while_waiting()
        return list(results)


def repair(model: CasadiModel, bsa: SweepResult, sea: SweepResult | None, params=None,
           prefix: bool = False) -> SweepResult:
    """Enforce the consistency rules on a sweep solved without its baseline.

    Points where BSA < SEA are re-solved with the SEA solution embedded (and
    as the floor); along t_f, points below their predecessor are re-solved
    with the predecessor continued (rest prepended).  Both starts are feasible
    with the bound's value, so the rules then hold for true optima.  With
    `prefix`, `sea` is a sweep of the sequence's prefix (SEA for SEA->DEC) and
    is embedded with the last phase at zero length (`optimize`'s ``prefix``).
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
            new = optimize(model, sol.spec, params=params, ocp=ocp, baseline=None if prefix else s,
                           prefix=s if prefix else None, previous=prev if bsa.kind == "tf" else None,
                           n_starts=0)
            new.info["repaired_from"] = sol.objective
            if new.objective > sol.objective:
                bsa.solutions[i] = new
        prev = bsa.solutions[i]
    return bsa


def refine_points(model: CasadiModel, result: SweepResult,
                  progress: Callable[[int, int, Solution], None] | None = None) -> SweepResult:
    """Mesh-refine every point of a sweep the way a single solve is (`testbed.optimal.refine`).

    The continuation runs on the sweep's one grid; each point's optimum is
    then moved onto the grid `testbed solve` starts that problem on (`regrid`) and refined
    from there on its own (near basins included), so a sweep point is the answer `solve`
    gives for that problem.  The points are
    independent and go two at a time (`fork_map`: both cores).
    """
    from testbed.optimal.parallel import fork_map, workers
    from testbed.optimal.refine import refine, regrid

    def certified(sol: Solution) -> Solution:
        return refine(model, regrid(model, sol, _own_spec(model, sol.spec)))

    sols = list(result.solutions)
    step = max(1, workers())
    t0 = time.perf_counter()
    for a in range(0, len(sols), step):
        idx = list(range(a, min(a + step, len(sols))))
        for i, fine in zip(idx, fork_map([lambda s=sols[i]: certified(s) for i in idx])):
            sols[i] = fine
        if progress is not None:
            progress(idx[-1] + 1, len(sols), sols[idx[-1]])
    return dataclasses.replace(result, solutions=sols, wall_time=result.wall_time + time.perf_counter() - t0)


def _own_spec(model: CasadiModel, spec: OcpSpec) -> OcpSpec:
    """`spec` on the grid a single solve of its problem gets (`make_spec` at its own t_f, not
    the sweep's horizon), degrees and Ipopt options as they are."""
    own = make_spec(spec.sequence, tf=spec.tf, tf_max=spec.tf_max, model=model).collocation
    if [c.degree for c in own] != [c.degree for c in spec.collocation]:
        return spec
    return dataclasses.replace(spec, collocation=own)


def sweep_with_baseline(source, params, sequence: Sequence[str], kind: str, values: Sequence[float],
                        tf_max: float = DEFAULT_TF_MAX, progress=None, workers: int = 2,
                        refine: bool = False, refine_progress=None) -> list:
    """A user's sweep on both cores, consistent by construction.

    Multi-phase sequence: the main process sweeps `sequence` (with progress)
    while a worker sweeps its last mode alone (the baseline); then `repair`
    enforces sequence >= baseline and, along t_f, monotonicity.  Single mode:
    the two halves of the values are swept in parallel and joined by `repair`.

    refine : bool
        Then mesh-refine every point of every result (`refine_points`): the
        certified value a single solve reports.

    Returns
    -------
    list of SweepResult
        ``[main]`` or ``[main, baseline]``.
    """
    model = model_from_source(source, params)
    results = _sweep_pair(model, params, sequence, kind, values, tf_max, progress, workers)
    if refine:
        total = sum(len(r.values) for r in results)
        done = [0]

        def tick(n, _total, sol):
            if refine_progress is not None:
                refine_progress(done[0] + n, total, sol)

        refined = []
        for r in results:
            refined.append(refine_points(model, r, tick))
            done[0] += len(r.values)
        results = refined
        if len(results) == 2:  # refined independently, a point can end below its baseline's
            results[0] = floor_refined(model, results[0], results[1])
    return results


def floor_refined(model: CasadiModel, main: SweepResult, base: SweepResult) -> SweepResult:
    """Refined points of `main` below `base`'s refined point at the same value (its suffix or
    prefix, refined on its own: BRK->SEA at t_f = 1 s ended at 5.8778 beside SEA's 5.8874 in a
    sweep of 0.5 and 1 s), re-solved from that point's embedding on its grid, where it is a
    floor, and refined again; the better of the two is kept."""
    sols = list(main.solutions)
    prefix = _is_prefix(main, base)
    lead = len(main.sequence) - len(base.sequence)
    for i, (sol, b) in enumerate(zip(sols, base.solutions)):
        if sol is None or b is None or main.values[i] != base.values[i] \
                or sol.objective >= b.objective - 1e-6 * max(abs(b.objective), 1.0):
            continue
        cols = (b.spec.collocation + sol.spec.collocation[len(base.sequence):] if prefix
                else sol.spec.collocation[:lead] + b.spec.collocation)
        spec = dataclasses.replace(sol.spec, collocation=cols)
        try:
            alt = optimize(model, spec, params=sol.params, baseline=None if prefix else b,
                           prefix=b if prefix else None, n_starts=0, suffixes=False, ladder=False, refine=True)
        except SolverError:
            continue
        if alt.objective > sol.objective:
            alt.info["repaired_from"] = sol.objective
            sols[i] = alt
    return dataclasses.replace(main, solutions=sols)


def _is_prefix(main: SweepResult, base: SweepResult) -> bool:
    """`base` sweeps the prefix of `main`'s sequence (not its last mode)."""
    return tuple(base.sequence) != tuple(main.sequence[-1:]) \
        and tuple(base.sequence) == tuple(main.sequence[:len(base.sequence)])


def _sweep_pair(model, params, sequence, kind, values, tf_max, progress, workers) -> list:
    values = list(values)
    sequence = tuple(sequence)
    source = str(model.saved_copy())  # workers load this model instead of recompiling
    # the last mode alone is the baseline where it can launch at every value; where it cannot
    # (DEC or STG from rest: SEA->DEC's sweep stopped with "DEC cannot launch"), the prefix is,
    # embedded with the last phase at zero length (SEA->DEC came out at 4.66 rad/s at t_f = 1 s
    # against SEA's 5.88 with neither)
    def launches(seq):
        return len(sequence) > 1 and not any(launch_refusal(model, seq, v if kind == "q0" else 0.0) for v in values)

    based = launches(sequence[-1:])
    prefixed = not based and launches(sequence[:-1])
    if workers <= 1 and based:
        base = sweep(model, sequence[-1:], kind, values, tf_max=tf_max)
        main = sweep(model, sequence, kind, values, baseline=base, tf_max=tf_max, progress=progress)
        return [main, base]
    if workers <= 1 and prefixed:
        pre = sweep(model, sequence[:-1], kind, values, tf_max=tf_max)
        main = sweep(model, sequence, kind, values, tf_max=tf_max, progress=progress)
        return [repair(model, main, pre, prefix=True), pre]
    if workers <= 1:
        main = sweep(model, sequence, kind, values, tf_max=tf_max, progress=progress)
        return [repair(model, main, None) if kind == "tf" and len(sequence) > 1 else main]
    with ProcessPoolExecutor(max_workers=1) as pool:
        if based or prefixed:
            sub = sequence[-1:] if based else sequence[:-1]
            fut = pool.submit(_sweeps_task, (source, params, [("b", sub, kind, values, None)], tf_max))
            main = sweep(model, sequence, kind, values, tf_max=tf_max, progress=progress)
            base = fut.result()["b"]
            return [repair(model, main, base, prefix=prefixed), base]
        order = sorted(values) if kind == "tf" else sorted(values, key=abs)
        lo, hi = order[: (len(order) + 1) // 2], order[(len(order) + 1) // 2:]
        fut = pool.submit(_sweeps_task, (source, params, [("hi", sequence, kind, hi, None)], tf_max)) if hi else None
        a = sweep(model, sequence, kind, lo, tf_max=tf_max, progress=progress)
        b = fut.result()["hi"] if fut is not None else None
    sols = {v: s for r in (a, b) if r is not None for v, s in zip(r.values, r.solutions)}
    main = SweepResult(kind, sequence, values, [sols[v] for v in values], a.wall_time + (b.wall_time if b else 0.0))
    return [repair(model, main, None) if kind == "tf" else main]
