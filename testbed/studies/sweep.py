"""Sweeps over t_f or q0: certified point by point, or with continuation on one grid.

`certified_sweep` solves every point with `solve_launch`, the answer `testbed solve` gives
(a user's refined sweep); `sweep` solves one sequence along a range on the sweep's one grid
(each point warm-started from its neighbour, a rest phase prepended: `reproduce` and
``--no-refine``); `sweep_with_baseline` runs a sequence and its baseline (last mode alone, or
prefix) either way, and without refinement `repair`s the consistency rules; `run_parallel`
spreads chains of sweeps over worker processes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import numbers
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from testbed.errors import RequestError, SolverError
from testbed.model import CasadiModel, load_model
from testbed.naming import parse_sequence
from testbed.optimal.globalize import optimize
from testbed.optimal.launch import DEFAULT_TF_MAX, check_model, make_spec, solve_launch
from testbed.optimal.ocp import Ocp, Solution, build_ocp
from testbed.optimal.parallel import keeps_ctrl_c, worker_pool
from testbed.optimal.problem import (OcpSpec, check_angle, check_count, check_horizon, launch_refusal, params_vector,
                                     sequence_arg)
from testbed.optimal.values import once

#: the kinds of sweep: fixed final times, or initial link angles with a free final time
KINDS = ("tf", "q0")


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
    """A model from a compiled model, a saved model folder, a .tb path or a factory taking
    `params` (all but the first picklable, for workers).  Workers get the folder of
    `CasadiModel.saved_copy`.

    `params` names the parameter set (``paper``, ``calibrated`` or a YAML file).  A compiled or
    saved model has its own set, recorded when it was compiled: another name is refused (the
    model's own values had been solved and labelled with the name asked for).  Overrides by
    name are not a set: `sweep_with_baseline` and `certified_sweep` take them as ``params``.
    """
    if isinstance(params, Mapping) or (params is not None and not isinstance(params, (str, os.PathLike))):
        raise RequestError(f"params={params!r}: here a parameter set is named (paper, calibrated or a YAML "
                           f"file); overrides by name go to sweep_with_baseline(source, {{'S.K': 20.0}}, ...) "
                           f"or certified_sweep(..., params=...)")
    if isinstance(source, CasadiModel):
        return _own_set(source, params)
    if callable(source):
        return source(params) if params is not None else source()
    if not isinstance(source, (str, os.PathLike)):
        raise RequestError(f"the model source must be a compiled model, a saved model folder or a .tb path, "
                           f"got {source!r}")
    if (Path(str(source)) / "model.json").is_file():
        return _own_set(load_model(source), params)
    from testbed.model_cache import compile_cached  # a .tb path given by the user

    return compile_cached(source, params=params)


def _set_names(params) -> set:
    """The names a model compiled with `params` may record as its set: the name itself, and for a
    YAML file its stem and the ``name`` it gives."""
    names = {str(params), Path(str(params)).stem}
    candidate = Path(str(params))
    if candidate.suffix in (".yaml", ".yml") or candidate.parent != Path("."):
        try:
            import yaml

            data = yaml.safe_load(candidate.read_text(encoding="utf-8"))
            if isinstance(data, dict) and data.get("name") is not None:
                names.add(str(data["name"]))
        except Exception:  # unreadable: the names above are all it can be
            pass
    return names


def _own_set(model: CasadiModel, params) -> CasadiModel:
    """`model` if `params` is None or names the set it was compiled with, else `RequestError`."""
    own = (model.options or {}).get("parameter_set")
    if params is None or own is None or own in _set_names(params):
        return model
    raise RequestError(f"this model was compiled with set {own!r}; pass the .tb path to use {str(params)!r}, "
                       f"or compile it with that set (testbed.compile_file(path, params={str(params)!r}))")


def _split_params(params) -> tuple:
    """``(set, overrides)`` of a sweep's `params`: a set's name or YAML file, or overrides by name
    (a mapping, or a parameter vector) applied to the model's set through the optimizer's own
    parameter path (`testbed.optimal.problem.params_vector`)."""
    if params is None or isinstance(params, (str, os.PathLike)):
        return params, None
    return None, params


def sweep_values(kind: str, values, what: str = "sweep") -> list:
    """`values` of a `kind` sweep as a list, checked before any solve: a known kind, at least one
    value, each a finite number (a t_f within the horizon), none twice (as the command line
    refuses ``--tf 0.3,0.3``).

    >>> sweep_values("tf", [0.3, 0.5])
    [0.3, 0.5]
    >>> sweep_values("TF", [0.3])
    Traceback (most recent call last):
    testbed.errors.RequestError: unknown sweep kind 'TF'; use 'tf' or 'q0'
    """
    if not isinstance(kind, str) or kind not in KINDS:
        raise RequestError(f"unknown sweep kind {kind!r}; use 'tf' or 'q0'")
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise RequestError(f"{what}: the {kind} values must be a list of numbers, got {values!r}")
    values = list(values)
    if not values:
        raise RequestError(f"{what}: no {kind} values to sweep; give at least one")
    for v in values:
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            unit = "s" if kind == "tf" else "rad"
            raise RequestError(f"{what}: every {kind} value must be a finite number (in {unit}), got {v!r}")
        if kind == "tf":
            check_horizon(v, "t_f")
        else:  # before any point is solved (10 and 20 had been solved as radians)
            check_angle(v, f"{what}: q0")
    once(values, [f"{v:g}" for v in values], kind, repr(values))
    return values


def _sequence(sequence) -> tuple:
    """One mode sequence of a sweep (``"BRK,SEA"`` as on the command line, or mode names)."""
    seq = sequence_arg(sequence)
    if not seq:
        raise RequestError("the mode sequence is empty")
    return seq


def sequences_arg(sequences) -> list:
    """The sequences of `certified_sweep`: a list of sequences, or a single one given as a string
    (``"BRK,SEA"``) or a tuple of mode names (``("SEA",)`` had been read as the sequences "S",
    "E", "A": "no mode named 'A'").  In a list, a string is one sequence (``["BRK,SEA", "SEA"]``).

    >>> sequences_arg(("BRK", "SEA")), sequences_arg(["BRK,SEA", ("SEA",)])
    ([('BRK', 'SEA')], [('BRK', 'SEA'), ('SEA',)])
    """
    if isinstance(sequences, str):
        return [_sequence(sequences)]
    if isinstance(sequences, tuple) and sequences and all(isinstance(m, str) for m in sequences):
        return [tuple(m for part in sequences for m in parse_sequence(part))]
    if isinstance(sequences, (bytes, Mapping)) or not hasattr(sequences, "__iter__"):
        raise RequestError(f"sequences must be a list of mode sequences, e.g. [('BRK', 'SEA'), ('SEA',)], "
                           f"got {sequences!r}")
    out = [_sequence(seq) for seq in sequences]
    if not out:
        raise RequestError("no mode sequence to sweep; give at least one, e.g. [('BRK', 'SEA')]")
    return out


@keeps_ctrl_c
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
    values = sweep_values(kind, values)
    sequence = _sequence(sequence)
    check_model(model, "sweep")
    if n_starts is not None:
        check_count(n_starts, "n_starts", 0)
    if kind == "q0":
        check_horizon(tf_max, "t_f max")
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
    name_of_set, overrides = _split_params(params)
    model = model_from_source(source, name_of_set)
    done: dict = {}
    for name, sequence, kind, values, base in chain:
        done[name] = sweep(model, sequence, kind, values, params=overrides, baseline=done.get(base), tf_max=tf_max)
    return done


def run_parallel(tasks: Sequence[tuple], workers: int = 2,
                 while_waiting: Callable[[], None] | None = None) -> list:
    """Run `_sweeps_task` jobs on `workers` forked processes (`fork_map`: in task order, each
    building its own solvers); `while_waiting` runs here once they are under way (in a row
    without workers).  The processes share one tree: when one has run out of jobs, its core
    goes to the starts of another's points (`reproduce`: the q0 experiment's worker had
    11.8 s of work, BSA-tf's 9.9 s, and then waited)."""
    from testbed.optimal.parallel import fork_map, in_this_process

    with in_this_process() if workers <= 1 else contextlib.nullcontext():
        return fork_map([lambda t=t: _sweeps_task(t) for t in tasks], n=max(1, workers),
                        while_waiting=while_waiting)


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


def point_spec(model: CasadiModel, sequence: Sequence[str], kind: str, value: float,
               tf_max: float = DEFAULT_TF_MAX, params=None) -> OcpSpec:
    """The problem of one sweep point as `testbed solve` states it (its own grid; `params`:
    overrides by name, None for the model's set)."""
    if params is None:  # as it always was
        return (make_spec(tuple(sequence), tf=value, model=model) if kind == "tf"
                else make_spec(tuple(sequence), tf_max=tf_max, q0=value, model=model))
    return (make_spec(tuple(sequence), tf=value, model=model, params=params) if kind == "tf"
            else make_spec(tuple(sequence), tf_max=tf_max, q0=value, model=model, params=params))


_WORKER_MODELS: dict = {}


def _solve_value(model: CasadiModel, sequences, kind: str, value: float, tf_max: float, params=None) -> list:
    """`solve_launch` of every sequence at one sweep value, in order, in this process: a later
    sequence that an earlier one globalized as its suffix or prefix (SEA in BRK->SEA) is not
    globalized again (`testbed.optimal.globalize.shared_optima`; the same answer)."""
    from testbed.optimal.globalize import shared_optima

    with shared_optima():
        return [solve_launch(model, point_spec(model, seq, kind, value, tf_max, params), params=params, check=False)
                for seq in sequences]


def _solve_value_task(args) -> list:
    """Worker: `_solve_value` (the model loaded once per worker)."""
    source, sequences, kind, value, tf_max, params = args
    if source not in _WORKER_MODELS:
        _WORKER_MODELS[source] = model_from_source(source, None)
    return _solve_value(_WORKER_MODELS[source], sequences, kind, value, tf_max, params)


@keeps_ctrl_c
def certified_sweep(model: CasadiModel, sequences: Sequence[Sequence[str]], kind: str,
                    values: Sequence[float], tf_max: float = DEFAULT_TF_MAX, workers: int = 2,
                    progress: Callable[[int, int, Solution], None] | None = None, params=None) -> list:
    """Every point of every sequence solved by `solve_launch` on its own: the certified answer
    `testbed solve` gives for that problem, by construction (issue 9: one problem, one answer).

    A continuation sweep refined point by point reached other basins than the solve on some
    points (``configs/sea.tb``, SEA at t_f = 0.8 s: 5.6354 against 5.6448 rad/s, 0.17 %):
    a point's coarse basins and its refinement path depend on where it was started from.
    The values are independent: on `workers` processes, each running the solves of one value
    whole (one core each), the longest first; which process solves a point never changes its
    answer.  With ``workers=1`` everything runs in this process
    (`testbed.optimal.parallel.in_this_process`).  A later sequence of `sequences` that is an
    earlier one's suffix or prefix (the baseline) reuses its globalization (`_solve_value`).
    It costs about 1.2-1.3x the continuation sweep refined point by point that it replaces
    (BRK->SEA and SEA over t_f = 0.1 ... 1 s on the BSA, the CLI on two workers, alternated:
    16.8-18.6 s against 12.7-16.7 s).

    `sequences` is a list of sequences, or one sequence (``("SEA",)``, ``"BRK,SEA"``:
    `sequences_arg`); `params`: overrides by name (or a parameter vector) on the model's set.
    Every point's problem is stated (and refused, if it cannot be posed) before any solve.
    """
    check_model(model, "certified_sweep")
    values = sweep_values(kind, values, "certified_sweep")
    sequences = sequences_arg(sequences)
    check_count(workers, "workers", 1)
    if kind == "q0":
        check_horizon(tf_max, "t_f max")
    if params is not None:
        params_vector(model, params)
    for seq in sequences:  # unknown modes, repeats, horizons: before the first solve
        for v in values:
            point_spec(model, seq, kind, v, tf_max, params)
    order = list(np.argsort(values)[::-1]) if kind == "tf" else list(range(len(values)))
    sols = [[None] * len(values) for _ in sequences]
    t0 = time.perf_counter()
    done = 0

    def record(i, found):
        nonlocal done
        for si, sol in enumerate(found):
            sols[si][i] = sol
            done += 1
            if progress is not None:
                progress(done, len(values) * len(sequences), sol)

    if workers <= 1 or len(values) <= 1:
        from testbed.optimal.parallel import in_this_process

        with in_this_process() if workers <= 1 else contextlib.nullcontext():
            for i in order:
                record(i, _solve_value(model, sequences, kind, values[i], tf_max, params))
    else:
        from concurrent.futures import as_completed

        source = str(model.saved_copy())  # workers load this model instead of recompiling
        with worker_pool(workers) as pool:
            futures = {pool.submit(_solve_value_task, (source, sequences, kind, values[i], tf_max, params)): i
                       for i in order}
            for fut in as_completed(futures):
                record(futures[fut], fut.result())
    wall = time.perf_counter() - t0
    return [SweepResult(kind, seq, values, sols[si], wall) for si, seq in enumerate(sequences)]


def baseline_sequence(model: CasadiModel, sequence: Sequence[str], kind: str, values: Sequence[float]) -> tuple | None:
    """What a sweep of `sequence` is compared with: its last mode alone where that can launch at
    every value, else its prefix where that can (SEA for SEA->DEC), else nothing."""
    sequence = tuple(sequence)

    def launches(seq):
        return len(sequence) > 1 and not any(launch_refusal(model, seq, v if kind == "q0" else 0.0) for v in values)

    if launches(sequence[-1:]):
        return sequence[-1:]
    if launches(sequence[:-1]):
        return sequence[:-1]
    return None


@keeps_ctrl_c
def sweep_with_baseline(source, params, sequence: Sequence[str], kind: str, values: Sequence[float],
                        tf_max: float = DEFAULT_TF_MAX, progress=None, workers: int = 2,
                        refine: bool = False) -> list:
    """A user's sweep on both cores, consistent by construction.

    refine : bool
        Every point is the single solve of its problem (`certified_sweep`): mesh-refined and
        certified, the value `testbed solve` reports for it; the baseline (below) too.
        `progress` is told of each point as it is solved (of the sequence or the baseline).

    Without `refine`, a continuation sweep on the sweep's one grid (`_sweep_pair`): the
    baseline (the last mode alone, or the prefix), then `sequence` with it embedded at every
    point (`repair` against a prefix, and along t_f for monotonicity); the same values with
    one worker or two.

    params : str, mapping or None
        The parameter set (a name or YAML file: a compiled `source` must have been compiled
        with it), or overrides by name on the model's set (``{"S.K": 25.0}``), applied as the
        optimizer applies them (`testbed.optimal.problem.params_vector`).

    Returns
    -------
    list of SweepResult
        ``[main]`` or ``[main, baseline]``.
    """
    values = sweep_values(kind, values, "sweep_with_baseline")
    sequence = _sequence(sequence)
    check_count(workers, "workers", 1)
    name_of_set, overrides = _split_params(params)
    model = model_from_source(source, name_of_set)
    if overrides is not None:
        params_vector(model, overrides)  # unknown names, values out of range: before any solve
    for mode in sequence:
        model.mode(mode)
    if refine:
        base = baseline_sequence(model, sequence, kind, values)
        return certified_sweep(model, [tuple(sequence)] + ([base] if base else []), kind, values,
                               tf_max=tf_max, workers=workers, progress=progress, params=overrides)
    return _sweep_pair(model, sequence, kind, values, tf_max, progress, workers, overrides)


def _sweep_pair(model, sequence, kind, values, tf_max, progress, workers, params=None) -> list:
    """The continuation sweep of `sequence` and of its baseline: the same computation with one
    worker or two.  The baseline first (each point's starts on both cores: `fork_map`), then
    the sequence with the baseline's point embedded at each value (or, for a prefix, `repair`
    against it); ``workers=1`` runs everything in this process (`in_this_process`).

    Solving the two sweeps side by side on a worker each (the sequence then `repair`ed against
    its baseline) or a single mode's two halves apart gave other values with two workers than
    with one: SEA-only over t_f = 0.1 ... 1 s, 4.1449 against 4.1797 rad/s at 0.5 s (its lower
    half was solved on its own horizon's grid)."""
    from testbed.optimal.parallel import in_this_process

    values = list(values)
    sequence = tuple(sequence)
    # the last mode alone is the baseline where it can launch at every value; where it cannot
    # (DEC or STG from rest: SEA->DEC's sweep stopped with "DEC cannot launch"), the prefix is,
    # embedded with the last phase at zero length (SEA->DEC came out at 4.66 rad/s at t_f = 1 s
    # against SEA's 5.88 with neither)
    base_seq = baseline_sequence(model, sequence, kind, values)
    n = len(values) * (2 if base_seq else 1)

    def told(offset):
        return None if progress is None else (lambda k, _total, sol: progress(offset + k, n, sol))

    with in_this_process() if workers <= 1 else contextlib.nullcontext():
        if base_seq is None:
            main = sweep(model, sequence, kind, values, params=params, tf_max=tf_max, progress=told(0))
            return [repair(model, main, None, params=params) if kind == "tf" and len(sequence) > 1 else main]
        base = sweep(model, base_seq, kind, values, params=params, tf_max=tf_max, progress=told(0))
        if base_seq == sequence[-1:]:
            main = sweep(model, sequence, kind, values, params=params, baseline=base, tf_max=tf_max,
                         progress=told(len(values)))
            return [main, base]
        main = sweep(model, sequence, kind, values, params=params, tf_max=tf_max, progress=told(len(values)))
        return [repair(model, main, base, params=params, prefix=True), base]
