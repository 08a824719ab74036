"""Identification: fit chosen parameters to one or several runs by nonlinear
least squares over the hybrid simulation, within the library's bounds.

Method (justified by ``benchmarks/bench_identify.py``): single shooting on the
logged command sequence (`testbed.identify.replay`), scipy's trust-region
reflective ``least_squares`` for the bounds, with the exact Jacobian from
CasADi forward sensitivities (one direction per fitted parameter and per
switch event; the delays act through their events' instants).  Residuals are
the simulated minus measured channels divided by a noise level per channel
(defaults: 1e-3 rad for angles, 1e-2 rad/s for velocities, 1 % of the largest
measured torque); after a first fit the levels are re-estimated from the
residuals and the fit is repeated from there; at its optimum they are
re-estimated once more from the final residuals, so that the covariance
``s² (JᵀJ)⁻¹`` gives standard errors on the data's own scale that do not depend
on the path the fit took (nor does the reported ``sigma``).
Each run's initial angles are fitted in the second round as well (nuisance
parameters, not reported): the first sample is only known to the encoders'
noise, and holding it fixed biases every estimate beyond its standard error.

Why single shooting and not multiple shooting with Ipopt: the runs are short
(1-2 s) and the open-loop replay is stable (friction, plastic impacts, a
velocity-commanded motor), so the single-shooting residual is well
conditioned, and it has only the fitted parameters as unknowns (a few, against
nx per shooting node); Gauss-Newton with the exact Jacobian converges in
10-25 iterations from the `paper` set.  The benchmark compares the exact
Jacobian with scipy's finite differences.

A parameter the data cannot see -- a Jacobian column that is (nearly) zero, or
that moves the predictions by less than the noise when the parameter changes by
its own magnitude (``NOISE_SENSITIVITY``), a direction of (nearly) singular
``JᵀJ``, a standard error larger than half the estimate, or an estimate that
moved by more than 3 standard errors while putting it back at its start value
raises the weighted residual by less than noise alone would (chi-square, 1 dof,
95 %) -- is flagged ``identifiable = False`` with the reason, and its standard
error is reported as infinite rather than as a confident number.  One with a
zero column (at the start or at the optimum) or one below the noise at the start
is not fitted at all: it keeps its start value (``frozen``) and the others are fitted without it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import yaml

from testbed.compiler import syntax as ast
from testbed.compiler.assembly import assemble
from testbed.compiler.library import load_library, load_parameter_set
from testbed.compiler.parser import parse
from testbed.errors import RequestError, UnknownParameterError, suggest
from testbed.identify.data import Run
from testbed.identify.replay import Replayer, initial_state_of
from testbed.model import CasadiModel

__all__ = ["FitResult", "fit", "library_bounds", "write_parameter_set", "default_sigma"]

#: singular values of the column-normalized Jacobian below this (relative) mark a near-singular direction
SINGULAR_TOL = 1e-3
#: a standard error above this fraction of |estimate| marks a poorly determined parameter
RELATIVE_SE_TOL = 0.5
#: a parameter whose change by its scale (its own magnitude; 10 ms for a delay) moves the
#: predictions by less than this, in noise units summed over all samples (the norm of its
#: weighted, scaled Jacobian column), is not seen by the data beyond their noise
NOISE_SENSITIVITY = 1.0
#: chi-square, 1 degree of freedom, 95 %: the least fall of the weighted residual (in units of s²)
#: from the start value to the estimate that noise alone would not give
CHI2_1DOF_95 = 3.841
#: weighted residuals (noise units) beyond this are a diverged simulation, capped
RESIDUAL_CAP = 1e6
#: Jacobian entries are bounded so that scipy's products of them cannot overflow
JACOBIAN_CAP = 1e100


@dataclass
class FitResult:
    names: list[str]
    start: np.ndarray
    estimate: np.ndarray
    std_error: np.ndarray
    correlation: np.ndarray
    identifiable: list[bool]
    reasons: list[str]
    p: np.ndarray  # the full parameter vector at the optimum
    cost: float
    iterations: int  # Jacobian evaluations (Gauss-Newton steps) over both rounds
    evaluations: int  # residual evaluations
    wall_time: float
    sigma: list[dict[str, float]]  # per run, the noise level per channel used in the final round
    rms: list[dict[str, float]]  # per run, per channel, at the optimum
    status: str
    singular_values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frozen: list[bool] = field(default_factory=list)  # kept at the start value: the data do not depend on it

    @property
    def converged(self) -> bool:
        """False for a fit stopped before it converged (``--max-iterations``): its
        standard errors are NaN, as ``s² (JᵀJ)⁻¹`` away from the optimum is none."""
        return not self.status.startswith("not converged")

    @property
    def frozen_names(self) -> list[str]:
        """The parameters kept at their start value (the data do not depend on them)."""
        return [n for n, f in zip(self.names, self.frozen) if f]

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "converged": self.converged,
            "parameters": [
                {"name": n, "start": float(s), "estimate": float(e),
                 # null, not 0 or the non-JSON Infinity/NaN: infinite (see "reason") or not converged
                 "std_error": float(se) if math.isfinite(se) else None,
                 "identifiable": ok, "reason": why, "fitted": n not in self.frozen_names}
                for n, s, e, se, ok, why in zip(self.names, self.start, self.estimate, self.std_error,
                                               self.identifiable, self.reasons)
            ],
            "correlation": [[None if not math.isfinite(v) else float(v) for v in row] for row in self.correlation],
            "cost": self.cost,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "wall_time": self.wall_time,
            "time_per_iteration": self.wall_time / max(self.iterations, 1),
            "sigma": self.sigma,
            "rms": self.rms,
            "singular_values": [float(v) for v in self.singular_values],
        }

    def format(self, units: dict[str, str] | None = None) -> str:
        units = units or {}
        w = max(len(n) for n in self.names)
        lines = [f"fit: {self.status}; {self.iterations} iterations, {self.evaluations} simulations, "
                 f"{self.wall_time:.2f} s",
                 f"  {'parameter':<{w}}  {'start':>11}  {'estimate':>11}  {'std error':>10}  unit"]
        for n, s, e, se, ok, why in zip(self.names, self.start, self.estimate, self.std_error,
                                       self.identifiable, self.reasons):
            se_text = f"{se:10.3g}" if math.isfinite(se) else f"{'n/a' if math.isnan(se) else '-':>10}"
            lines.append(f"  {n:<{w}}  {s:11.5g}  {e:11.5g}  {se_text}  {units.get(n, '')}"
                         + ("" if ok else f"   NOT IDENTIFIABLE: {why}")
                         + (f"   {NOT_CONVERGED_SE}" if math.isnan(se) else ""))
        if len(self.names) > 1:
            lines.append("  correlation")
            for n, row in zip(self.names, self.correlation):
                lines.append(f"  {n:<{w}}  " + " ".join(f"{v:+6.2f}" if math.isfinite(v) else "     -" for v in row))
        return "\n".join(lines)


def default_sigma(name: str, values: np.ndarray) -> float:
    """Noise level assumed for a channel before the residuals say better.

    >>> default_sigma("q", np.zeros(3)), default_sigma("tau_s_S", np.array([0.0, -2.0]))
    (0.001, 0.02)
    """
    if name.startswith("tau_s_"):
        return max(0.01 * float(np.max(np.abs(values))), 1e-3)
    if name.endswith("_dot"):
        return 1e-2
    return 1e-3


def library_bounds(model: CasadiModel, source_text: str, path: str = "<string>",
                   library: str | None = None, libraries: Sequence[str | Path] = ()) -> dict[str, tuple[float, float]]:
    """Bounds of every parameter from the library (``min`` / ``min_exclusive``;
    no upper bound).  A strict lower bound 0 becomes a small positive floor.
    `libraries` are the user's library files the model was compiled with (``--library``).

    >>> from testbed.compiler import compile_text
    >>> b = library_bounds(compile_text("M-S-B-C-L"), "M-S-B-C-L")
    >>> b["L.L"][0] > 0, b["B.delay_engage"], b["S.alpha"]
    (True, (0.0, inf), (-inf, inf))
    """
    lib = load_library(library, layers=tuple(libraries))
    asm = assemble(parse(source_text, path), lib, load_parameter_set(None, lib))
    specs = {f"model.{k}": v for k, v in lib.model_parameters.items()}
    for inst in asm.instances:
        for pname, spec in inst.type.parameters.items():
            specs[f"{inst.name}.{pname}"] = spec
    out = {}
    for name in model.param_names:
        spec = specs.get(name)
        lo = -math.inf
        if spec is not None and spec.min is not None:
            lo = float(spec.min)
        if spec is not None and spec.min_exclusive is not None:
            lo = max(lo, float(spec.min_exclusive))
        out[name] = (lo, math.inf)
    for body in model.bodies:  # an inertia may not reach 0: the replay would divide by it
        for part in body.parts:
            if part in out:
                lo, hi = out[part]
                out[part] = (max(lo, 1e-7), hi)
    return out


def _file_values(source_text: str, path: str, library: str | None, libraries: Sequence[str | Path] = ()
                 ) -> tuple[dict[str, str], dict[str, float], ast.Config]:
    """Module type per instance, every parameter's value from the library and
    the .tb file alone (no parameter set): ``"S2.K" -> 30.0``, ``"model.eps" -> ...``,
    and the parsed file."""
    lib = load_library(library, layers=tuple(libraries))
    config = parse(source_text, path)
    asm = assemble(config, lib, load_parameter_set(None, lib))
    values = {f"model.{k}": float(v) for k, v in asm.model_values.items()}
    for inst in asm.instances:
        values.update({f"{inst.name}.{k}": float(v) for k, v in inst.values.items()})
    return {inst.name: inst.type.name for inst in asm.instances}, values, config


class _Problem:
    """Residuals and Jacobian of the stacked runs for the fitted names."""

    def __init__(self, model: CasadiModel, runs: Sequence[Run], names: list[str], p_base: np.ndarray,
                 replayer: Replayer):
        self.model, self.runs, self.names = model, list(runs), names
        self.p_base = np.asarray(p_base, dtype=float)
        self.idx = [model.param_index(n) for n in names]
        self.replayer = replayer
        self.channels = [tuple(r.measured) for r in self.runs]
        self.sigma = [{c: default_sigma(c, y) for c, y in r.measured.items()} for r in self.runs]
        # the initial angles of each run are known only to the encoders' noise: fitted along
        # (nuisance parameters, not reported), else that noise biases every estimate
        self.free = []
        coord = {b.name: b.coordinate for b in model.bodies}
        for r in self.runs:
            derived = {coord[s.output_body] for s in model.springs if f"phi_{s.name}" in r.measured}
            self.free.append(tuple(i for i, s in enumerate(model.state_names)
                                   if not s.endswith("_dot") and not s.startswith("h_")
                                   and (s in r.measured or s in derived)))
        self.x0 = [initial_state_of(model, r) for r in self.runs]
        self.free_all, self.free = self.free, [() for _ in self.runs]  # the first round keeps x0 fixed
        self.nfev = 0
        self.njev = 0
        self._last = None

    @property
    def sigma(self) -> list[dict[str, float]]:
        """Each run's noise level per channel, the weights of the residuals."""
        return self._sigma

    @sigma.setter
    def sigma(self, value: list[dict[str, float]]) -> None:
        self._sigma = value
        self._last = None  # the cached evaluation was weighted by the old levels

    @property
    def n_nuisance(self) -> int:
        return sum(len(f) for f in self.free)

    def p_of(self, theta: np.ndarray) -> np.ndarray:
        p = self.p_base.copy()
        p[self.idx] = theta[: len(self.idx)]
        return p

    def x0_of(self, theta: np.ndarray) -> list[np.ndarray]:
        out, k = [], len(self.idx)
        for x0, free in zip(self.x0, self.free):
            x = x0.copy()
            x[list(free)] = theta[k:k + len(free)]
            k += len(free)
            out.append(x)
        return out

    def theta0(self, p: np.ndarray) -> np.ndarray:
        return np.concatenate([p[self.idx]] + [x0[list(f)] for x0, f in zip(self.x0, self.free)])

    def _eval(self, theta: np.ndarray, jac: bool):
        key = (tuple(theta), jac)
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        p = self.p_of(theta)
        res, jacs = [], []
        k = len(self.names)
        for run, chans, x0, free, every, sigma in zip(self.runs, self.channels, self.x0_of(theta), self.free,
                                                      self.free_all, self.sigma):
            if jac:
                # always the directions of every initial angle: one CasADi graph per run for both rounds
                with np.errstate(over="ignore", invalid="ignore"):  # a diverged replay: handled below
                    Y, Jr, _ = self.replayer.sensitivities(run, p, self.names, chans, x0=x0, x0_free=every)
                J = np.zeros(Jr.shape[:2] + (len(theta),))
                nn = len(self.names)
                J[:, :, :nn] = Jr[:, :, :nn]
                if free:
                    J[:, :, k:k + len(free)] = Jr[:, :, nn:]
                k += len(free)
            else:
                with np.errstate(over="ignore", invalid="ignore"):  # a diverged replay: handled below
                    rep = self.replayer.replay(run, p, x0=x0, channels=chans)
                Y, J = np.array([rep.channels[c] for c in chans]), None
            w = np.array([1.0 / sigma[c] for c in chans])[:, None]
            meas = np.array([run.measured[c] for c in chans])
            with np.errstate(over="ignore", invalid="ignore"):
                r = ((Y - meas) * w).ravel()
                res.append(r)
                if jac:
                    jacs.append((J * w[:, :, None]).reshape(-1, len(theta)))
        r = np.concatenate(res)
        # a diverged simulation (parameters far off): a large, finite residual.  Not only the
        # non-finite ones: a residual of 1e200 had overflowed scipy's cost (``np.dot(f, f)``,
        # a raw "RuntimeWarning: overflow encountered in dot"); bounded at RESIDUAL_CAP the
        # cost stays finite and the step is rejected as any that raises the cost
        bad = ~np.isfinite(r) | (np.abs(r) > RESIDUAL_CAP)
        if bad.any():
            r = np.where(np.isfinite(r), np.clip(r, -RESIDUAL_CAP, RESIDUAL_CAP), RESIDUAL_CAP)
        Jout = None
        if jac:
            Jout = np.nan_to_num(np.vstack(jacs), nan=0.0, posinf=0.0, neginf=0.0)
            Jout[bad] = 0.0  # no slope where the residual was capped
            np.clip(Jout, -JACOBIAN_CAP, JACOBIAN_CAP, out=Jout)
        out = (r, Jout)
        self._last = (key, out)
        return out

    def residual(self, theta: np.ndarray) -> np.ndarray:
        self.nfev += 1
        return self._eval(np.asarray(theta, dtype=float), False)[0]

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        self.njev += 1
        return self._eval(np.asarray(theta, dtype=float), True)[1]

    def rms(self, theta: np.ndarray) -> list[dict[str, float]]:
        p = self.p_of(theta)
        out = []
        for run, chans, x0 in zip(self.runs, self.channels, self.x0_of(theta)):
            rep = self.replayer.replay(run, p, x0=x0, channels=chans)
            out.append({c: float(np.sqrt(np.mean((rep.channels[c] - run.measured[c]) ** 2))) for c in chans})
        return out


def fit(model: CasadiModel, runs: Sequence[Run], names: Sequence[str], p0: np.ndarray | None = None,
        bounds: dict[str, tuple[float, float]] | None = None, jacobian: str = "casadi",
        reweight: bool = True, max_iterations: int = 100, replayer: Replayer | None = None) -> FitResult:
    """Fit `names` (``"L.L"``, ``"S.alpha"``, ``"B.delay_engage"``, ...) to `runs`.

    Parameters
    ----------
    model : the model (compiled with ``hysteresis=True`` to fit Bouc-Wen factors).
    runs : measured runs (`testbed.identify.data.read_run`).
    names : parameters to fit; the others keep their value in `p0`.
    p0 : starting parameter vector (default ``model.p0()``, the chosen set).
    bounds : {name: (lo, hi)}; default: no bounds except positive inertias
        (the CLI passes `library_bounds`).
    jacobian : ``"casadi"`` (exact forward sensitivities) or ``"2-point"``
        (scipy's finite differences; for the benchmark).
    reweight : re-estimate each channel's noise level from the first fit's
        residuals and fit again from there.

    Examples
    --------
    >>> res = fit(model, [run], ["L.L", "L.tau_C"])   # doctest: +SKIP
    >>> res.estimate, res.std_error, res.identifiable  # doctest: +SKIP
    """
    names = list(names)
    if not names:
        raise RequestError("nothing to fit: give parameters, e.g. --fit L.L,L.tau_C")
    if max_iterations < 1:
        raise RequestError(f"--max-iterations must be at least 1, got {max_iterations}")
    for n in names:
        if n not in model.param_names:
            raise UnknownParameterError(f"--fit: the model has no parameter {n!r}{suggest(n, model.param_names)}")
    if len(set(names)) != len(names):
        raise RequestError(f"--fit lists a parameter twice: {', '.join(names)}")
    hyst = [n for n in names if n.split(".")[-1] in ("alpha", "beta", "gamma")]
    if hyst and not model.options.get("hysteresis"):
        raise RequestError(f"fitting {', '.join(hyst)} needs the model compiled with hysteresis "
                           f"(compile_file(..., hysteresis=True) or --hysteresis)")
    p0 = model.p0() if p0 is None else np.asarray(p0, dtype=float)
    replayer = replayer or Replayer(model)
    b = bounds or {}
    # a parameter the data do not depend on is not fitted: the optimizer had moved such a
    # column freely (B.delay_engage 0.022 -> 5.2 s on a run with no brake engagement) and
    # `-o` wrote the value.  Frozen at the start, and any that turns out so at the optimum
    # is frozen too and the others fitted again.
    # "Zero" is absolute as well as relative: a lone L.L whose column was 2e-4 noise units (the
    # link hanging at rest, q only encoder noise) had passed the relative test against itself
    # and been fitted into the noise, 0.052 -> 0.0049 +- 8.8e-05, unflagged.
    frozen = _unseen(model, runs, names, p0, b, replayer)
    start = time.perf_counter()
    while True:
        live = [n for n in names if n not in frozen]
        core = _fit_live(model, runs, live, p0, b, jacobian, reweight, max_iterations, replayer) if live else None
        newly = {n: why for n, why in zip(live, core.reasons) if why in (_ZERO, _NOISE)} if core else {}
        if not newly:
            break
        frozen.update(newly)
    return _with_frozen(model, runs, names, frozen, p0, core, replayer, time.perf_counter() - start)


_ZERO = "the data do not depend on it (zero sensitivity)"
#: the reason of a parameter whose sensitivity is below the noise (`NOISE_SENSITIVITY`)
_NOISE = "the data do not depend on it beyond noise (changing it moves the fit by less than the noise)"
#: the reason of a parameter whose fitted change is no better than noise would give (`CHI2_1DOF_95`)
_NO_BETTER = ("not identifiable: its fitted change does not reduce the weighted residual by more than "
              "noise alone would (chi-square {:.3g} < {:.3g}, 1 dof)")
#: said beside a standard error that is not given because the fit did not converge
NOT_CONVERGED_SE = "std error n/a (fit not converged)"
#: the reason of a standard error that cannot be computed (``JᵀJ`` singular in its direction)
SINGULAR_REASON = "no standard error: JᵀJ is singular in its direction"
#: the reason given for a parameter that was not fitted
FROZEN_REASON = _ZERO + "; kept at its start value, not fitted"
_KEPT = "; kept at its start value, not fitted"


def _scale(model: CasadiModel, names: Sequence[str], values: np.ndarray) -> np.ndarray:
    delay_names = {d for sw in model.switches for d in (sw.delay_engage, sw.delay_release) if d}
    return np.array([0.01 if n in delay_names else max(abs(v), 1e-3) for n, v in zip(names, values)])


def _unseen(model: CasadiModel, runs: Sequence[Run], names: list[str], p0: np.ndarray,
            bounds: dict[str, tuple[float, float]], replayer: Replayer) -> dict[str, str]:
    """{name: reason} of the names the data do not see at the start: a Jacobian column that
    is zero relative to the others, or whose change of the parameter by its scale moves the
    predictions by less than the assumed noise (`NOISE_SENSITIVITY`)."""
    prob = _Problem(model, runs, names, p0, replayer)
    theta = prob.theta0(p0)
    lo = np.array([bounds.get(n, (-math.inf, math.inf))[0] for n in names])
    hi = np.array([bounds.get(n, (-math.inf, math.inf))[1] for n in names])
    theta = np.clip(theta, lo, hi)
    J = prob.jacobian(theta)
    norms = np.linalg.norm(J * _scale(model, names, theta), axis=0)
    top = float(norms.max()) if len(norms) else 0.0
    out = {}
    for n, v in zip(names, norms):
        if v <= 1e-8 * max(top, 1e-300):
            out[n] = _ZERO
        elif v < NOISE_SENSITIVITY:
            out[n] = _NOISE
    return out


def _with_frozen(model: CasadiModel, runs: Sequence[Run], names: list[str], frozen: dict[str, str],
                 p0: np.ndarray, core: FitResult | None, replayer: Replayer, wall: float) -> FitResult:
    """`core` (the fit of the names not frozen) as a result over all `names`."""
    idx = [model.param_index(n) for n in names]
    k = len(names)
    est, se = p0[idx].copy(), np.full(k, np.inf)
    corr = np.full((k, k), np.nan)
    ok, why = [False] * k, [frozen.get(n, _ZERO) + _KEPT for n in names]
    live = [j for j, n in enumerate(names) if n not in frozen]
    if core is not None:
        for a, j in enumerate(live):
            est[j], se[j], ok[j], why[j] = core.estimate[a], core.std_error[a], core.identifiable[a], core.reasons[a]
            for b_, jb in enumerate(live):
                corr[j, jb] = core.correlation[a, b_]
        return FitResult(names, p0[idx].copy(), est, se, corr, ok, why, core.p, core.cost, core.iterations,
                         core.evaluations, wall, core.sigma, core.rms, core.status,
                         core.singular_values, [n in frozen for n in names])
    prob = _Problem(model, runs, names, p0, replayer)
    theta = prob.theta0(p0)
    r = prob.residual(theta)
    return FitResult(names, p0[idx].copy(), est, se, corr, ok, why, p0.copy(), 0.5 * float(r @ r), 0, prob.nfev,
                     wall, prob.sigma, prob.rms(theta),
                     "nothing fitted: the data do not depend on " + ", ".join(names), np.zeros(0), [True] * k)


def _fit_live(model: CasadiModel, runs: Sequence[Run], names: list[str], p0: np.ndarray,
              b: dict[str, tuple[float, float]], jacobian: str, reweight: bool, max_iterations: int,
              replayer: Replayer) -> FitResult:
    from scipy.optimize import least_squares

    prob = _Problem(model, runs, names, p0, replayer)
    lo_p = np.array([b.get(n, (-math.inf, math.inf))[0] for n in names])
    hi_p = np.array([b.get(n, (-math.inf, math.inf))[1] for n in names])
    for body in model.bodies:
        for j, n in enumerate(names):
            if n in body.parts:
                lo_p[j] = max(lo_p[j], 1e-7)
    scale_p = _scale(model, names, p0[prob.idx])
    start = time.perf_counter()
    jac = prob.jacobian if jacobian == "casadi" else "2-point"

    def solve(theta):
        nn = prob.n_nuisance
        lo = np.concatenate([lo_p, np.full(nn, -math.inf)])
        hi = np.concatenate([hi_p, np.full(nn, math.inf)])
        scale = np.concatenate([scale_p, np.full(nn, 1e-3)])
        prob._last = None
        return least_squares(prob.residual, np.clip(theta, lo, hi), jac=jac, bounds=(lo, hi), x_scale=scale,
                             method="trf", ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=max_iterations), scale

    # round 1: x0 as measured, assumed noise levels; round 2: from there with each
    # channel's noise level estimated from round 1's residuals and the initial angles free
    sol, scale = solve(prob.theta0(p0))
    njev = int(sol.njev or 0)
    if reweight:
        prob.sigma = [{c: max(v, 1e-12) for c, v in d.items()} for d in prob.rms(sol.x)]
    prob.free = prob.free_all
    sol, scale = solve(prob.theta0(prob.p_of(sol.x)))
    njev += int(sol.njev or 0)
    nn = prob.n_nuisance
    theta = sol.x
    if reweight:
        # the noise levels of the statistics are the final fit's own residuals, not round 1's:
        # a round 1 stopped in a poor local minimum had inflated them (q 0.053 rad against a
        # truth of 1e-3) and with them every standard error, 10-13x from one start, while the
        # estimates agreed with those from another start
        prob.sigma = [{c: max(v, 1e-12) for c, v in d.items()} for d in prob.rms(theta)]
    wall = time.perf_counter() - start
    J = prob.jacobian(theta)
    r = prob.residual(theta)
    m, n = J.shape
    dof = max(m - n, 1)
    s2 = float(r @ r) / dof
    k = len(names)
    se, corr, ok, why, sv = _statistics(J, theta, scale, s2, names + [f"x0[{i}]" for i in range(nn)])
    se, corr, ok, why = se[:k], corr[:k, :k], ok[:k], why[:k]
    status = sol.message if sol.success else f"not converged: {sol.message}"
    if sol.success:
        # a likelihood-ratio check of each estimate that moved by more than 3 standard errors:
        # put back at its start value (the others and the initial angles held at the optimum:
        # a fall of the residual no smaller than the profile's), the weighted residual must
        # rise by more than noise alone would give; else the linearized standard error is no
        # measure of what the data say
        start_theta = np.clip(p0[prob.idx], lo_p, hi_p)
        for j in range(k):
            if not (ok[j] and math.isfinite(se[j]) and abs(theta[j] - start_theta[j]) > 3 * se[j]):
                continue
            back = theta.copy()
            back[j] = start_theta[j]
            rb = prob.residual(back)
            chi2 = (float(rb @ rb) - float(r @ r)) / max(s2, 1e-300)
            if chi2 < CHI2_1DOF_95:
                ok[j], why[j], se[j] = False, _NO_BETTER.format(chi2, CHI2_1DOF_95), math.inf
    if not sol.success:
        # s² (JᵀJ)⁻¹ at the point the fit stopped is no standard error (it had printed as one,
        # even 0); and the flag drawn from it neither
        for j in range(k):
            if math.isfinite(se[j]):
                se[j] = math.nan
                if why[j].startswith("standard error"):
                    ok[j], why[j] = True, ""
    # the cost in the final weights (those of `sigma` and of the standard errors)
    return FitResult(names, p0[prob.idx].copy(), theta[:k], se, corr, ok, why, prob.p_of(theta),
                     0.5 * float(r @ r), njev, prob.nfev, wall, prob.sigma, prob.rms(theta), status, sv)


def _statistics(J: np.ndarray, theta: np.ndarray, scale: np.ndarray, s2: float, names: list[str]):
    # (a column below the noise at the optimum has no test of its own here: its standard error,
    # no smaller than s / |column|, is then above its scale, as a rule flagged as above half the
    # estimate below; one below the noise at the start is frozen by `_unseen`)
    n = J.shape[1]
    Js = J * scale  # columns in the parameters' own scale
    norms = np.linalg.norm(Js, axis=0)
    ok = [True] * n
    why = [""] * n
    top = float(norms.max()) if n else 0.0
    for j in range(n):
        if norms[j] <= 1e-8 * max(top, 1e-300):
            ok[j] = False
            why[j] = _ZERO
    live = [j for j in range(n) if ok[j]]
    sv = np.zeros(0)
    if live:
        Jn = Js[:, live] / norms[live]
        _, sv, Vt = np.linalg.svd(Jn, full_matrices=False)
        for k in np.nonzero(sv < SINGULAR_TOL * sv[0])[0]:
            involved = [live[i] for i in np.nonzero(np.abs(Vt[k]) > 0.3)[0]]
            for j in involved:
                ok[j] = False
                others = [names[i] for i in involved if i != j]
                why[j] = ("cannot be told apart from " + ", ".join(others)) if others else "near-singular direction"
    cov = np.full((n, n), np.nan)
    live = [j for j in range(n) if not why[j].startswith("the data")]
    if live:
        # inverted with unit columns, scaled back: the raw columns' norms differ by their units
        # (an inertia's column 1e7 times another's), JᵀJ by that squared, and pinv's cut-off had
        # dropped the small column's direction whole -- a standard error of exactly 0
        c = np.linalg.norm(J[:, live], axis=0)
        Jc = J[:, live] / c
        cov_live = s2 * np.linalg.pinv(Jc.T @ Jc, rcond=1e-12) / np.outer(c, c)
        for a, ja in enumerate(live):
            for b, jb in enumerate(live):
                cov[ja, jb] = cov_live[a, b]
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    se = np.where(np.isnan(se), np.inf, se)
    for j in range(n):
        if ok[j] and s2 > 0 and not se[j] > 0:  # a direction pinv cut: not known, not known exactly
            ok[j], why[j] = False, SINGULAR_REASON
        if ok[j] and math.isfinite(se[j]) and se[j] > RELATIVE_SE_TOL * max(abs(theta[j]), 1e-12):
            ok[j] = False
            why[j] = f"standard error {se[j]:.3g} is more than {RELATIVE_SE_TOL:.0%} of the estimate"
        if not ok[j] and not why[j].startswith("standard error"):
            se[j] = np.inf  # zero sensitivity or a near-singular direction: no confident number
    d = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(d, d)
    return se, corr, ok, why, sv


def write_parameter_set(model: CasadiModel, p: np.ndarray, path: str | Path, source_text: str,
                        source_path: str = "<string>", name: str | None = None, doc: str = "",
                        fitted: Sequence[str] = (), library: str | None = None, comments: Sequence[str] = (),
                        notes: dict[str, str] | None = None, libraries: Sequence[str | Path] = ()) -> Path:
    """Write `p` as a parameter-set YAML that ``--params FILE`` accepts: every
    parameter whose value differs from the library's default, by module type.
    `notes` ({parameter: text}) end that parameter's line as a ``#`` comment (e.g.
    that a value was kept at its start, not identified).  `libraries` are the
    user's library files the model was compiled with (``--library``).

    Raises
    ------
    RequestError
        Two instances of one module type would need different values: a
        parameter set holds one value per module type and parameter, and applies
        it to every instance whose .tb declaration does not set the parameter.
        Nothing is written; the message gives the .tb declaration that holds the
        instance's value instead.

    Examples
    --------
    >>> import os, tempfile, testbed
    >>> m = testbed.compile_text("M-S-B-C-L", params="calibrated")
    >>> f = write_parameter_set(m, m.p0(**{"L.d": 0.07}), os.path.join(tempfile.mkdtemp(), "fit.yaml"),
    ...                         "M-S-B-C-L", fitted=["L.d"])
    >>> print(f.read_text())
    name: fit
    doc: identified by testbed identify
    modules:
      Link:
        L: 0.052 kg*m^2
        d: 0.07 N*m*s/rad
    <BLANKLINE>
    >>> float(testbed.compile_text("M-S-B-C-L", params=str(f)).p0()[m.param_index("L.d")])
    0.07
    """
    lib = load_library(library, layers=tuple(libraries))
    types, in_file, config = _file_values(source_text, source_path, library, libraries)
    fitted = set(fitted)
    # every instance that takes (module type, parameter) from a parameter set, i.e. whose
    # .tb declaration does not set it: the set's one value applies to all of them
    takers: dict[tuple[str, str], list[tuple[str, float, str]]] = {}
    defaults: dict[tuple[str, str], float] = {}
    for par, value in zip(model.parameters, p):
        inst, pname = par.name.split(".", 1)
        if inst == "model":
            tname, spec = "model", lib.model_parameters.get(pname)
        else:
            tname = types.get(inst)
            spec = lib.modules[tname].parameters.get(pname) if tname else None
        if spec is None:
            continue
        value = float(value)
        here = in_file.get(par.name, spec.value)
        if not math.isclose(here, spec.value, rel_tol=1e-12, abs_tol=0.0):
            # the .tb file sets this one, and a .tb value wins over any parameter set
            if not math.isclose(value, here, rel_tol=1e-12, abs_tol=0.0):
                raise RequestError(f"{source_path} sets {par.name} = {here:g} {par.unit}, which overrides any "
                                   f"parameter set; write the identified {value!r} {par.unit} there instead")
            continue
        key = (tname, pname)
        takers.setdefault(key, []).append((par.name, value, par.unit))
        defaults[key] = spec.value
    sections: dict[str, dict[str, str]] = {}
    line_notes: dict[tuple[str, str], str] = {}
    conflicts: list[tuple[tuple[str, str], list[tuple[str, float, str]]]] = []
    for key, items in takers.items():
        if not any(n in fitted or not math.isclose(v, defaults[key], rel_tol=1e-12, abs_tol=0.0)
                   for n, v, _ in items):
            continue  # the library's value, for every instance: nothing to write
        # S1.K fitted to 18.2 had been written as `Spring: K: 18.2`, which set S2.K as well
        if any(not math.isclose(v, items[0][1], rel_tol=1e-12) for _, v, _ in items):
            conflicts.append((key, items))
            continue
        tname, pname = key
        if notes:
            line_notes.update({key: notes[n] for n, _, _ in items if n in notes})
        unit = _unit_text(items[0][2])
        sections.setdefault(tname, {})[pname] = f"{items[0][1]!r} {unit}".strip()
    if conflicts:
        raise RequestError(_conflict_message(conflicts, fitted, config, types, source_path, path))
    data = {"name": name or Path(path).stem, "doc": doc or "identified by testbed identify"}
    mods = {k: v for k, v in sections.items() if k != "model"}
    data["modules"] = mods
    if "model" in sections:
        data["model"] = sections["model"]
    path = Path(path)
    text = "".join(f"# {c}\n" for c in comments) + _annotate(yaml.safe_dump(data, sort_keys=False), line_notes)
    path.write_text(text)
    return path


def _unit_text(unit: str) -> str:
    return unit if unit not in ("", "1", "dimensionless") else ""


def _conflict_message(conflicts, fitted: set[str], config: ast.Config, types: dict[str, str],
                      source_path: str, path: str | Path) -> str:
    """Why a parameter set cannot hold these values, and the .tb declarations that can.

    The declarations are for the fitted instances among those that disagree (all of them
    when none was fitted), merged with what the file already declares for the instance."""
    said, lines = [], {}
    for (tname, pname), items in conflicts:
        insts = [n.split(".", 1)[0] for n, _, _ in items]
        unit = _unit_text(items[0][2])
        values = [f"{n} = {v:.6g}{' ' + unit if unit else ''}" + (" (fitted)" if n in fitted else "")
                  for n, v, _ in items]
        said.append(f"its {tname}.{pname} would apply to {'both' if len(insts) == 2 else 'all of'} "
                    f"{_and(insts)} of {source_path}, but {_and(values)}")
        chosen = [it for it in items if it[0] in fitted] or items
        for n, v, _ in chosen:
            lines.setdefault(n.split(".", 1)[0], []).append(f"{pname} = {v:.6g}{' ' + unit if unit else ''}")
    decls = {d.name.text: d for d in config.instances}
    out = []
    for inst, assigns in lines.items():
        decl = decls.get(inst)
        if decl is None:
            out.append(f"    {inst}: {types[inst]}({', '.join(assigns)})")
        else:
            old = [f"{a.name.text} = {_argument_text(a.value)}" for a in decl.arguments]
            out.append(f"    {inst}: {decl.type.text}({', '.join(old + assigns)})   # replaces line {decl.pos.line}")
    many = sum(len(a) for a in lines.values()) > 1
    what = "fitted value" if any(n in fitted for _, items in conflicts for n, _, _ in items) else "value"
    return (f"cannot write {path}: a parameter set holds one value per module type, and " + "; ".join(said)
            + f"; nothing written. Write the {what}{'s' if many else ''} into {source_path} instead "
            f"(a value there wins over any parameter set):\n" + "\n".join(out))


def _and(words: Sequence[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def _argument_text(value) -> str:
    if isinstance(value, ast.Quantity):
        return f"{value.number:g}" + (f" {value.unit}" if value.unit else "")
    return value.text


def _annotate(text: str, notes: dict[tuple[str, str], str]) -> str:
    """End the line of (module type, parameter) in a dumped parameter set with ``# note``.

    >>> print(_annotate("modules:\\n  Brake:\\n    delay_engage: 0.022 s\\n", {("Brake", "delay_engage"): "kept"}))
    modules:
      Brake:
        delay_engage: 0.022 s  # kept
    <BLANKLINE>
    """
    if not notes:
        return text
    out, top, section = [], None, None
    for line in text.splitlines():
        indent = len(line) - len(line.lstrip(" "))
        key = line.strip().split(":", 1)[0]
        if indent == 0:
            top, section = key, ("model" if key == "model" else None)
        elif indent == 2 and top == "modules":
            section = key
        elif section is not None and (section, key) in notes and indent == (2 if top == "model" else 4):
            line = f"{line}  # {notes[(section, key)]}"
        out.append(line)
    return "\n".join(out) + "\n"
