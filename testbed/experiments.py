"""The paper's two launch experiments (Sec. IV-B/C) and `reproduce`.

* ``tf``: start at rest at xi = 0, fixed t_f in 0.1 ... 1.0 s, BRK->SEA vs SEA-only.
* ``q0``: start at rest with the link at q0 = 10 ... 50 deg, free t_f <= 0.5 s,
  maximize the speed in the direction the link falls, STG->SEA vs SEA-only.

"SEA-only" is the same BSA hardware used in SEA mode only (as in the paper),
so the consistency rules hold exactly: BSA >= SEA and BSA(t_f) non-decreasing.
Each experiment runs in its own worker process (two at a time: both cores);
a worker compiles the model and builds each OCP once, solves the SEA sweep with
continuation, then the BSA sweep with continuation plus the SEA solution of
the same point embedded (`testbed.globalize`).
"""

from __future__ import annotations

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
    """Radau degree 3; 10 intervals per leading phase, ~30 per second (>= 20) in the last.

    The last phase carries the launch (bang-bang commands, impacts of friction
    at velocity reversals); 30 intervals over 1 s keep collocation vs
    simulation under 0.5 %.
    """
    last = Collocation("radau", 3, max(20, int(math.ceil(30 * min(horizon, 1.0)))))
    if horizon > 1.0:
        last = Collocation("radau", 3, int(math.ceil(30 * horizon)))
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
          ocp: Ocp | None = None, n_starts: int = 6) -> SweepResult:
    """Solve `sequence` along a sweep with continuation (sequential, one OCP).

    Parameters
    ----------
    kind : {"tf", "q0"}
        ``tf``: fixed final times (values in s), start at rest at 0;
        ``q0``: initial link angles (values in rad), free t_f <= `tf_max`.
    baseline : SweepResult, optional
        Solutions of a suffix sequence at the same values, embedded as starts.

    Examples
    --------
    >>> res = sweep(model, ("SEA",), "tf", [0.5, 1.0])   # doctest: +SKIP
    """
    if kind not in ("tf", "q0"):
        raise RequestError(f"unknown sweep kind {kind!r}; use 'tf' or 'q0'")
    values = list(values)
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


def _experiment_task(args) -> tuple:
    """Worker: one experiment (SEA-only sweep, then the BSA sweep on top)."""
    source, params, kind, values, bsa_seq, sea_seq, tf_max = args
    model = load_model(source, params)
    sea = sweep(model, sea_seq, kind, values, tf_max=tf_max)
    bsa = sweep(model, bsa_seq, kind, values, baseline=sea, tf_max=tf_max)
    return kind, bsa, sea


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
            lines.append(f"{name:<{w}}  {paper:>8.3f}  {ours:>8.3f}")
        lines.append(f"consistency: " + ", ".join(f"{k}={'ok' if v else 'VIOLATED'}" for k, v in self.checks.items()))
        lines.append(f"wall time {self.wall_time:.1f} s (parameter set {self.params})")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        def sw(r):
            return {"values": list(map(float, r.values)), "objectives": list(map(float, r.objectives)),
                    "durations": [list(map(float, s.durations)) for s in r.solutions],
                    "wall_time": r.wall_time}
        return {"params": self.params, "table": [{"quantity": a, "paper": b, "testbed": c} for a, b, c in self.table],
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
    tasks = [(source, params, "tf", list(tf_values), ("BRK", "SEA"), ("SEA",), 0.5),
             (source, params, "q0", q0, ("STG", "SEA"), ("SEA",), 0.5)]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
            results = list(pool.map(_experiment_task, tasks))
    else:
        results = [_experiment_task(t) for t in tasks]
    res = {kind: (bsa, sea) for kind, bsa, sea in results}
    tf_b, tf_s = res["tf"]
    q_b, q_s = res["q0"]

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
    checks = {**consistency(tf_b, tf_s), **consistency(q_b, q_s)}
    rep = Reproduction(params, (tf_b, tf_s), (q_b, q_s), table, time.perf_counter() - t0, checks=checks)
    if out is not None:
        from testbed.solution import write_reproduction

        rep.files = write_reproduction(rep, out)
    rep.wall_time = time.perf_counter() - t0
    return rep
