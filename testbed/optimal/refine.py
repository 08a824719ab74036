"""Mesh refinement: control the discretization error of a solution.

The default grid (`testbed.optimal.launch.default_collocation`) is coarse on
purpose: the globalization runs many starts on it.  Its optimum can be about
1 % low (a pumping profile needs more intervals) and the path bounds, held at
the collocation points only, can be exceeded between them (|phi| 0.3016 for a
bound of 0.3).  `refine` takes the globalized solution and, as GPOPS-II and
ICLOCS do, h-refines where the error is largest:

1. Simulate the optimal command at 1 kHz (CVODES, `verify`): the mismatch of
   the final velocity, the worst state deviation per phase, and the worst
   path-bound excess in the simulation.
2. If the last two refinements each changed the objective by less than
   `tol_objective` (0.05 %), the simulation agrees within `tol_simulation` (0.1 %) and every
   path bound holds within `tol_path` (0.1 % of the bound), stop.
3. Else multiply the intervals of the phases whose state error is at least a
   quarter of the worst by 4 (the first time: the default grid is coarse by
   design) or 2 (later), keep zero-length phases as
   they are, and re-solve warm from the current solution (its collocation
   polynomials interpolated onto the new grid: one short Ipopt run, same
   basin).  With a path excess, the spring and angle bounds are also
   tightened by the measured excess for the re-solve (a back-off, once the
   objective has nearly converged: refining alone shrinks the excess first),
   so the simulated trajectory lands inside.  On the first refinement the
   starts of the best and near basins (`Solution.alternatives`) are re-solved
   on the finer grid too: a coarse grid merges near basins, and the best
   fine-grid basin is not always the refined coarse best.
4. Once converged, the same starts are re-solved once more on the final grid
   (a certificate of the basin on that grid); if one beats the refined best
   by more than `tol_objective`, it takes over and the refinement goes on.

The record is ``solution.info["discretization"]``: the final grid (intervals
per phase), the estimated discretization error (the relative objective change
of the last refinement), the simulation figures and every round.

Nothing here is single-joint: the simulation check compares the spec's
objective (`testbed.optimal.problem.terminal_value`: a body's velocity, or a
model Function such as an arm's tip speed), the path bounds are every state
bound and spring of `ProblemData`, and the back-off tightens every motor's
angle bound.  The arm's throw (`testbed.optimal.throw.solve_throw`) refines
its best event order's solution with the same `refine`.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict

import numpy as np

from testbed.model import CasadiModel
from testbed.optimal.problem import OcpSpec
from testbed.optimal.simulate import verify
from testbed.optimal.transcription import Ocp, Solution, build_ocp

TOL_OBJECTIVE = 5e-4
TOL_SIMULATION = 1e-3
TOL_PATH = 1e-3
#: starts re-solved cold on the final grid (the first ones: one per near basin, the best first)
FINAL_SEEDS = 3

_OCPS: "OrderedDict[tuple, Ocp]" = OrderedDict()
_OCPS_MAX = 32


def cached_ocp(model: CasadiModel, spec: OcpSpec) -> Ocp:
    """`build_ocp`, built once per (model, structure) in this process (the last 32 kept)."""
    key = (id(model), spec.structure)
    ocp = _OCPS.get(key)
    if ocp is None or ocp.model is not model:
        ocp = build_ocp(model, spec)
        _OCPS[key] = ocp
    _OCPS.move_to_end(key)
    while len(_OCPS) > _OCPS_MAX:
        _OCPS.popitem(last=False)
    return ocp


def _converged(check: dict, changes: list, tol_objective, tol_simulation, tol_path) -> bool:
    """The last two refinements each moved the objective by < `tol_objective` (one small step can
    be luck: a basin that the finer grid then leaves), and the simulation and path bounds agree."""
    return (len(changes) >= 2 and max(changes[-2:]) < tol_objective and check["mismatch"] < tol_simulation
            and check["path_violation"] < tol_path)


def refine(model: CasadiModel, sol: Solution, tol_objective: float = TOL_OBJECTIVE,
           tol_simulation: float = TOL_SIMULATION, tol_path: float = TOL_PATH,
           max_rounds: int = 4, max_intervals: int = 320) -> Solution:
    """h-refine `sol` until its objective, simulation and path bounds are converged.

    Returns the refined solution (or `sol` itself if no refinement succeeded),
    with ``info["discretization"]`` and ``info["simulation"]`` set.  Never
    raises for a failed refinement: the last converged grid is kept and the
    record says ``converged: False``.

    Examples
    --------
    >>> fine = refine(model, optimize(model, spec))              # doctest: +SKIP
    >>> fine.info["discretization"]["error_estimate"] < 5e-4     # doctest: +SKIP
    True
    """
    current = sol
    check = verify(model, current)
    rounds = [{"grid": _grid(current.spec), "objective": current.objective, "mismatch": check["mismatch"],
               "path_violation": check["path_violation"]}]
    change = None
    changes: list = []
    backoff = 0.0
    runs = [0]
    checked, certified = None, False
    seeds = list(sol.alternatives)
    for _ in range(2 * max_rounds + 1):  # at most max_rounds refinements, each perhaps followed by a check
        settled = _converged(check, changes, tol_objective, tol_simulation, tol_path)
        spec = None if settled else _refined_spec(current, check, max_intervals,
                                                  factor=4 if len(rounds) == 1 else 2)
        last_small = _converged(check, changes[-1:] * 2, tol_objective, tol_simulation, tol_path)
        if settled or (spec is None and last_small):
            # certify the grid: the seeds re-solved cold on it must not find a better basin
            # (at the grid cap one small step and this check stand for the second small step)
            if checked == _grid(current.spec) or not seeds:  # checked on this grid already (or nothing to check)
                certified = settled or checked == _grid(current.spec)
                break
            checked = _grid(current.spec)
            rival = _best_of(model, current.spec, seeds[:FINAL_SEEDS], sol.params, runs)
            rounds.append({"grid": _grid(current.spec), "final_check": None if rival is None else rival.objective})
            if rival is None or rival.objective <= current.objective * (1 + tol_objective):
                certified = True
                break
            change = (rival.objective - current.objective) / max(abs(current.objective), 1e-9)
            changes.append(change)
            rival.info = {**current.info, **{k: v for k, v in rival.info.items() if k not in current.info}}
            rival.alternatives = []
            current = rival
            check = verify(model, current)
            continue
        if spec is None or sum("change" in r for r in rounds) >= max_rounds:
            break
        if check["path_violation"] >= tol_path and changes and changes[-1] < 4 * tol_objective:
            # the grid is nearly converged and a bound is still exceeded between the points: back off
            backoff = min(backoff + check["path_violation"] + 0.25 * tol_path, 0.05)
        nxt = _resolve(model, spec, current, backoff, sol.params, runs)
        # basins reorder on the first refinement; later ones only move the best (warm)
        alternatives = current.alternatives if len(rounds) < 2 else []
        for alt in alternatives:  # starts of the best and near basins, re-solved on the finer grid
            cand = _resolve(model, spec, alt, backoff, sol.params, runs)
            if cand is not None and (nxt is None or cand.objective > nxt.objective * (1 + 1e-6)):
                rounds.append({"grid": _grid(spec), "basin_switch": cand.objective,
                               "from": None if nxt is None else nxt.objective})
                nxt = cand
        if nxt is None:
            rounds.append({"grid": _grid(spec), "status": "failed"})
            break
        nxt.alternatives = alternatives
        change = abs(nxt.objective - current.objective) / max(abs(current.objective), 1e-9)
        changes.append(change)
        nxt.info = {**current.info, **{k: v for k, v in nxt.info.items() if k not in current.info}}
        current = nxt
        check = verify(model, current)
        rounds.append({"grid": _grid(spec), "objective": current.objective, "change": change,
                       "mismatch": check["mismatch"], "path_violation": check["path_violation"],
                       "backoff": backoff, "iterations": current.iterations})
    if "effort" in current.info:  # the whole solve's Ipopt effort, refinement included
        current.info["effort"] = {"ipopt_runs": current.info["effort"]["ipopt_runs"] + runs[0],
                                  "iterations": current.info["effort"]["iterations"]
                                  + sum(r.get("iterations", 0) for r in rounds)}
    current.info["simulation"] = check
    current.info["discretization"] = {
        "grid": _grid(current.spec),
        "scheme": f"{current.spec.collocation[-1].scheme} degree {current.spec.collocation[-1].degree}",
        "error_estimate": change,
        "simulation_mismatch": check["mismatch"],
        "path_violation": check["path_violation"],
        "path_worst": check["path_worst"],
        "converged": certified,
        "iterations": int(sum(r.get("iterations", 0) for r in rounds)),
        "ipopt_runs": runs[0],
        "rounds": rounds,
    }
    return current


def _grid(spec: OcpSpec) -> list[int]:
    return [c.intervals for c in spec.collocation]


def _best_of(model: CasadiModel, spec: OcpSpec, guesses, params, runs: list) -> Solution | None:
    best = None
    for g in guesses:
        cand = _resolve(model, spec, g, 0.0, params, runs)
        if cand is not None and (best is None or cand.objective > best.objective):
            best = cand
    return best


def _refined_spec(sol: Solution, check: dict, max_intervals: int, factor: int = 2) -> OcpSpec | None:
    """Multiply by `factor` the intervals of the phases with the largest simulation error."""
    errs = check["phase_state_error"]
    live = [ph for ph, T in enumerate(sol.durations) if T > 0]
    if not live:
        return None
    worst = max(errs[ph] for ph in live)
    cols = list(sol.spec.collocation)
    changed = False
    for ph in live:
        if (errs[ph] >= 0.25 * worst or ph == live[-1] and worst == 0) and cols[ph].intervals * 2 <= max_intervals:
            cols[ph] = dataclasses.replace(cols[ph], intervals=min(cols[ph].intervals * factor, max_intervals))
            changed = True
    if not changed:
        return None
    return dataclasses.replace(sol.spec, collocation=tuple(cols))


#: a warm re-solve on a finer grid that loses more than this (relative) has left its basin
DROP = 0.01


def _resolve(model: CasadiModel, spec: OcpSpec, guess, backoff: float, params, runs: list) -> Solution | None:
    """Re-solve on the new grid from `guess` (a solution: warm; phases: a start),
    path bounds tightened by `backoff` (relative).  A warm re-solve must stay
    within `DROP` of the guess's value (else it wandered off: None)."""
    ocp = cached_ocp(model, spec)
    tight = _tightened(model, params, backoff) if backoff > 0 else params
    warm = isinstance(guess, Solution)
    floor = guess.objective - (DROP + backoff) * abs(guess.objective) if warm else -math.inf
    for variant in ("fast", "careful") if warm else ("fast",):
        nxt = ocp.solve(tight, guess=guess, spec=spec, raise_on_failure=False, variant=variant)
        runs[0] += 1
        if nxt.success and nxt.objective >= floor:
            nxt.params = params  # report against the stated bounds
            return nxt
    return None


def _tightened(model: CasadiModel, params, backoff: float):
    """The parameter vector with the angle and spring bounds scaled by (1 - backoff): every
    motor's angle bound (``theta``, or ``<joint>.theta`` of an arm) and every spring's."""
    pv = np.array(params, dtype=float)
    names = {name for key, name in model.limits.items() if key in model.state_names and not key.endswith("_dot")}
    for s in model.springs:
        names |= {n for n in (s.phi_max, s.tau_max) if n}
    for n in names:
        if n is not None and math.isfinite(pv[model.param_index(n)]):
            pv[model.param_index(n)] *= 1 - backoff
    return pv

