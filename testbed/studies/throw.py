"""The arm experiment (issue 11): the optimal throw over t_f = 0.3 ... 1.0 s for the
two-joint BSA arm (every joint BRK -> SEA, event orders enumerated), the same arm in
SEA only, and the arm built of SEA joints; the consistency checks, the table and
the figures."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from testbed.compiler import compile_file
from testbed.resources import data_path
from testbed.errors import TestbedError
from testbed.model import CasadiModel
from testbed.naming import machine_spelling
from testbed.optimal.parallel import fork_map, keeps_ctrl_c
from testbed.optimal.throw import (Objective, ThrowResult, ThrowSpec, certify_throw, continue_certified,
                                   solve_throw)

THROW_TF = tuple(round(0.3 + 0.1 * k, 1) for k in range(8))  # 0.3 ... 1.0 s
TOLERANCE = 1e-6
#: non-decreasing in t_f on the screening grid, relative.  Its 10 intervals a phase get longer
#: as t_f grows, so the shorter t_f's optimum continued by rest is not exactly representable on
#: the longer one's grid (SEA only: 1.8229 m/s at 0.4 s; at 0.5 s no start, nor the floor repair
#: from that continuation, reaches above 1.8016 on 10 intervals), and the screening values carry
#: up to 7 % discretization error; BSA >= SEA only (an exact embedding) stays strict, and the
#: certified values are checked within `CERTIFIED_TOLERANCE`
SCREENING_MONOTONE_TOLERANCE = 2e-2
#: the rules on certified (refined) values: two values' discretization errors (0.05 % each) apart
CERTIFIED_TOLERANCE = 1e-3


@dataclass
class ThrowStudy:
    """Every point of the experiment and its checks."""

    rows: list[dict]
    results: dict  # (series, tf) -> ThrowResult
    checks: list[dict]
    figures: list[Path] = field(default_factory=list)

    @property
    def consistent(self) -> bool:
        return all(c["ok"] for c in self.checks)


def _joint_names(model: CasadiModel) -> list[str]:
    return [j["name"] for j in model.options["arm"]["joints"]]


def throw_sweep(bsa: CasadiModel, sea: CasadiModel | None = None, tfs: Sequence[float] = THROW_TF,
                objective: Objective = Objective(), n_starts: int = 3, intervals: int = 10,
                progress: Callable[[str], None] | None = None, certify: bool = False) -> ThrowStudy:
    """Solve the throw at every t_f for the three series and check the consistency rules.

    Series: ``bsa`` (the BSA arm, each joint BRK -> SEA), ``bsa_sea_only`` (the same arm,
    every joint SEA only: the BSA problem with zero-length braked phases) and ``sea``
    (the arm of SEA joints, `sea`).  Checks: bsa >= bsa_sea_only at every t_f, and each
    series non-decreasing in t_f (continuation by braked rest makes both hold for a
    correct optimizer).

    With `certify`, every point's best event order is then mesh-refined as a single
    throw is (`certify_throw`, two points at a time): the rows get ``<series>_certified``
    values, and the same rules are checked on them within `CERTIFIED_TOLERANCE` (each
    certified value carries up to 0.05 % of discretization error).  Along t_f a
    certified point is at least its shorter neighbour continued by rest
    (`continue_certified`): refinement follows each point's own basin.

    Examples
    --------
    >>> study = throw_sweep(compile_file("configs/arm2_bsa.tb"), tfs=(0.4, 0.6))   # doctest: +SKIP
    >>> study.consistent                                                         # doctest: +SKIP
    True
    """
    joints = _joint_names(bsa)
    bsa_seq = tuple((j, ("BRK", "SEA")) for j in joints)
    sea_seq = tuple((j, ("SEA",)) for j in joints)
    cache_bsa: dict = {}
    cache_sea: dict = {}
    results: dict = {}
    rows = []
    prev: dict[str, ThrowResult | None] = {"bsa": None, "bsa_sea_only": None, "sea": None}
    for tf in sorted(tfs):
        row: dict = {"tf": float(tf)}

        def run(series: str, model: CasadiModel, seq, cache, baseline=None) -> ThrowResult | None:
            spec = ThrowSpec(seq, objective=objective, tf=float(tf), intervals=intervals)
            try:
                # the screening grid throughout: the consistency rules compare points on one grid
                # (a refined point against a coarse neighbour would test the grids, not the optimizer)
                res = solve_throw(model, spec, n_starts=n_starts, baseline=baseline, previous=prev[series],
                                  cache=cache, refine=False)
            except TestbedError as exc:  # a SolverError: report the point, keep the sweep
                row[series] = math.nan
                row[f"{series}_status"] = exc.message[:60]
                return None
            results[(series, float(tf))] = res
            prev[series] = res
            row[series] = res.objective
            row[f"{series}_mismatch"] = res.verification.get("mismatch", math.nan)
            row[f"{series}_audit"] = res.audit.get("relative_residual", math.nan)
            return res

        base = run("bsa_sea_only", bsa, sea_seq, cache_bsa)
        best = run("bsa", bsa, bsa_seq, cache_bsa, baseline=base)
        if best is not None:
            row["order"] = best.interleaving.label()
            row["release"] = best.release_order()
            row["switch_times"] = [e["time"] for e in best.events()]
        if sea is not None:
            run("sea", sea, tuple((j, ("SEA",)) for j in _joint_names(sea)), cache_sea)
        if row.get("bsa") and row.get("bsa_sea_only"):
            row["gain_percent"] = 100.0 * (row["bsa"] / row["bsa_sea_only"] - 1.0)
        rows.append(row)
        if progress:
            progress(f"t_f = {tf:.2f} s: BSA arm {row.get('bsa', math.nan):.3f}, SEA only "
                     f"{row.get('bsa_sea_only', math.nan):.3f}" + (f", SEA arm {row.get('sea', math.nan):.3f}"
                                                                   if sea is not None else ""))
    names = ["bsa", "bsa_sea_only"] + (["sea"] if sea else [])
    checks = consistency(rows, names, monotone_tol=SCREENING_MONOTONE_TOLERANCE)
    if certify:
        models = {"bsa": bsa, "bsa_sea_only": bsa, "sea": sea}
        keys = list(results)
        fines = dict(zip(keys, fork_map([lambda k=k: certify_throw(models[k[0]], results[k]) for k in keys])))
        for s in names:  # along t_f, a certified point is at least the shorter one continued by rest
            pts = sorted((k for k in keys if k[0] == s), key=lambda k: k[1])
            for a, b in zip(pts, pts[1:]):
                fines[b] = continue_certified(models[s], fines[b], fines[a])
        for k in keys:
            results[k] = fine = fines[k]
            row = next(r for r in rows if r["tf"] == k[1])
            row[f"{k[0]}_certified"] = fine.objective
            row[f"{k[0]}_grid"] = (fine.discretization or {}).get("grid")
            row[f"{k[0]}_converged"] = (fine.discretization or {}).get("converged")
            if k[0] == "bsa":  # the certified throw's event order (refinement may change it)
                row["order"] = fine.interleaving.label()
                row["release"] = fine.release_order()
                row["switch_times"] = [e["time"] for e in fine.events()]
            if progress:
                progress(f"certified {k[0]} at t_f = {k[1]:.2f} s: {fine.objective:.4f}")
        for r in rows:
            if r.get("bsa_certified") and r.get("bsa_sea_only_certified"):
                r["gain_percent_screened"] = r.get("gain_percent")
                r["gain_percent"] = 100.0 * (r["bsa_certified"] / r["bsa_sea_only_certified"] - 1.0)
        certified = [{"tf": r["tf"], **{s: r.get(f"{s}_certified", math.nan) for s in names}} for r in rows]
        checks += [dict(c, rule=c["rule"] + " (certified)")
                   for c in consistency(certified, names, tol=CERTIFIED_TOLERANCE, relative=True)]
    return ThrowStudy(rows, results, checks)


def consistency(rows: Sequence[dict], series: Sequence[str], tol: float = TOLERANCE,
                relative: bool = False, monotone_tol: float | None = None) -> list[dict]:
    """The rules of SPEC §5 over a sweep's rows (`tol` absolute, or relative to the larger value;
    `monotone_tol`, relative, for the non-decreasing rule instead, if given).

    >>> [c["ok"] for c in consistency([{"tf": .3, "bsa": 1.0, "bsa_sea_only": 0.9},
    ...                                {"tf": .4, "bsa": 1.1, "bsa_sea_only": 1.0}], ["bsa", "bsa_sea_only"])]
    [True, True, True, True]
    """
    checks = []
    for r in rows:
        a, b = r.get("bsa", math.nan), r.get("bsa_sea_only", math.nan)
        slack = tol * max(abs(a), abs(b)) if relative else tol
        checks.append({"rule": f"BSA arm >= SEA only at t_f = {r['tf']:.2f} s", "ok": bool(a >= b - slack),
                       "values": (a, b)})
    for s in series:
        values = [r.get(s, math.nan) for r in rows]
        def slack(v1, v2):
            if monotone_tol is not None:
                return monotone_tol * max(abs(v1), abs(v2))
            return tol * max(abs(v1), abs(v2)) if relative else tol

        ok = all(v2 >= v1 - slack(v1, v2) for v1, v2 in zip(values, values[1:]))
        rule = f"{s} non-decreasing in t_f" + (f" (within {100 * monotone_tol:g} %)" if monotone_tol else "")
        checks.append({"rule": rule, "ok": bool(ok), "values": tuple(values)})
    return checks


#: the mark of a certified value whose mesh refinement did not converge (footnoted under the table)
NOT_CONVERGED = "~"


def table(study: ThrowStudy) -> str:
    """The experiment's table as text: the screening values, then (if certified) the certified
    ones, marked `NOT_CONVERGED` where their refinement did not converge, and the gain of the
    BSA arm over SEA only, of the certified values when there are some.

    >>> rows = [{"tf": 0.3, "bsa": 1.79, "bsa_sea_only": 1.41, "gain_percent": 26.4, "bsa_certified": 1.794,
    ...          "bsa_sea_only_certified": 1.419, "bsa_converged": True, "bsa_sea_only_converged": False}]
    >>> text = table(ThrowStudy(rows, {}, []))
    >>> text.splitlines()[2].split()[:5]
    ['0.30', '1.790', '1.410', '1.7940', '1.4190~']
    >>> "gain (certified)" in text.splitlines()[0], text.count("~ not converged")
    (True, 1)
    """
    has_sea = any("sea" in r for r in study.rows)
    cert = any("bsa_certified" in r for r in study.rows)
    names = ["bsa", "bsa_sea_only"] + (["sea"] if has_sea else [])
    screened = {"bsa": "BSA arm", "bsa_sea_only": "SEA only", "sea": "SEA arm"}
    if cert:
        heads = [("t_f [s]", 7), ("screening: BSA arm", 18), ("SEA only", 8)] + ([("SEA arm", 8)] if has_sea else []) \
            + [("certified: BSA arm", 18), ("SEA only", 9)] + ([("SEA arm", 9)] if has_sea else []) \
            + [("gain (certified)", 16)]
        tail = "event order / release (certified)"
    else:
        heads = [("t_f [s]", 7)] + [(screened[s], 8) for s in names[:2]] + [("gain", 6)] \
            + ([("SEA arm", 8)] if has_sea else [])
        tail = "event order / release"
    head = "  ".join(f"{h:>{w}}" for h, w in heads) + "  " + tail
    lines = [head, "-" * len(head)]
    unconverged = []
    for r in study.rows:
        gain = f"{r.get('gain_percent', math.nan):5.1f}%"
        cells = [f"{r['tf']:7.2f}"]
        if cert:
            cells += [f"{r.get(s, math.nan):{w}.3f}" for s, w in zip(names, (18, 8, 8))]
            for s, w in zip(names, (18, 9, 9)):
                mark = NOT_CONVERGED if r.get(f"{s}_converged") is False else " "
                if mark != " ":
                    unconverged.append(f"{screened[s]} at {r['tf']:.2f} s")
                cells.append(f"{r.get(f'{s}_certified', math.nan):{w - 1}.4f}{mark}")
            cells.append(f"{gain:>16}")
        else:
            cells += [f"{r.get('bsa', math.nan):8.3f}", f"{r.get('bsa_sea_only', math.nan):8.3f}", f"{gain:>6}"]
            if has_sea:
                cells.append(f"{r.get('sea', math.nan):8.3f}")
        lines.append("  ".join(cells) + "  " + r.get("release", r.get("bsa_status", "")))
    lines.append("")
    if unconverged:
        lines += [f"{NOT_CONVERGED} not converged (the mesh refinement stopped before its error tolerance; "
                  f"<series>_converged false in the JSON): {', '.join(unconverged)}", ""]
    lines += [("ok    " if c["ok"] else "FAIL  ") + c["rule"] for c in study.checks]
    return "\n".join(lines) + "\n"


def sweep_series(rows: Sequence[dict]) -> tuple[list[tuple[str, str]], str]:
    """The columns `plot_throw_sweep` draws and the figure's title: the certified values
    (``<series>_certified``) where the rows have them, else the screening ones, saying which.

    >>> sweep_series([{"tf": 0.5, "bsa": 2.4, "bsa_certified": 2.43}])[0][0]
    ('bsa_certified', 'BSA arm, BRK→SEA per joint')
    >>> sweep_series([{"tf": 0.5, "bsa": 2.4}])[1]
    'screening values (10-interval grid, not certified: --no-refine)'
    """
    labels = [("bsa", "BSA arm, BRK→SEA per joint"), ("bsa_sea_only", "BSA arm, SEA only"), ("sea", "SEA arm")]
    if any(f"{s}_certified" in r for r in rows for s, _ in labels):
        return [(f"{s}_certified", label) for s, label in labels], "certified values (mesh-refined)"
    return labels, "screening values (10-interval grid, not certified: --no-refine)"


@keeps_ctrl_c
def run_experiment(out: Path | None = None, params: str = "calibrated", tfs: Sequence[float] = THROW_TF,
                   n_starts: int = 3, intervals: int = 10, gif: bool = False,
                   progress: Callable[[str], None] | None = None, certify: bool = True) -> ThrowStudy:
    """`testbed throw --experiment`: compile both configs, sweep, check, write table and figures."""
    bsa = compile_file(data_path("arm2_bsa.tb"), params=params)
    sea = compile_file(data_path("arm2_sea.tb"), params=params)
    study = throw_sweep(bsa, sea, tfs, n_starts=n_starts, intervals=intervals, progress=progress, certify=certify)
    if out is not None:
        from testbed.report.arm_plots import plot_strobe, plot_throw_sweep, write_gif

        out.mkdir(parents=True, exist_ok=True)
        series, title = sweep_series(study.rows)
        study.figures.append(plot_throw_sweep(study.rows, series, out / "throw_sweep.png", title=title))
        last = max(tfs)
        for series, model in (("bsa", bsa), ("sea", sea)):
            res = study.results.get((series, float(last)))
            if res is not None:
                study.figures.append(plot_strobe(model, res, out / f"throw_strobe_{series}.png"))
                if gif:
                    study.figures.append(write_gif(model, res, out / f"throw_{series}.gif"))
        (out / "throw.txt").write_text(table(study))
        rows = machine_spelling({"rows": study.rows, "checks": study.checks})
        (out / "throw.json").write_text(json.dumps(rows, indent=2, default=_json_default))
    return study


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float) and math.isnan(v):
        return None
    return str(v)
