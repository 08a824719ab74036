"""Forward simulation of the hybrid model: verification of OCP solutions and
open-loop replays on perturbed models (Bouc-Wen hysteresis, switch delays).

Two integrators:

* `rollout` -- fixed-step RK4 with a feedback law, cheap; used for
  dynamically consistent initial guesses (`testbed.globalize`).
* `simulate` -- CasADi CVODES (rel/abs tol 1e-10) over each control interval
  with the piecewise-constant optimal command and the impact map
  ``g_<MODE>`` at each switch; used for `verify` and `replay`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from testbed.model import CasadiModel
from testbed.ocp import PhaseTrajectory, Solution, _sx, initial_state

#: u = law(t_local, x) for one phase of a rollout
Law = Callable[[float, np.ndarray], float]


def rollout(model: CasadiModel, p: np.ndarray, x0: np.ndarray,
            phases: Sequence[tuple[str, float, Law]], dt: float = 2e-3) -> list[PhaseTrajectory]:
    """Simulate phases ``(mode, duration, law)`` with RK4 and zero-order-held u.

    Returns one `PhaseTrajectory` per phase (local time); the reset map of each
    entered mode is applied at its start.

    Examples
    --------
    >>> traj = rollout(model, model.p0(), x0, [("SEA", 1.0, lambda t, x: 0.0)])  # doctest: +SKIP
    """
    x = np.asarray(x0, dtype=float).copy()
    out = []
    for i, (mode, T, law) in enumerate(phases):
        step = _rk4_step(model, mode)
        if i > 0:
            x = np.array(model.g(mode)(x, p)).ravel()
        n = max(int(np.ceil(T / dt)), 1) if T > 0 else 0
        h = T / n if n else 0.0
        ts, xs, us = [0.0], [x.copy()], []
        for k in range(n):
            u = float(law(k * h, x))
            x = np.array(step(x, u, p, h)).ravel()
            ts.append((k + 1) * h)
            xs.append(x.copy())
            us.append(u)
        if not us:
            us = [0.0]
        out.append(PhaseTrajectory(mode, float(T), np.array(ts), np.array(xs),
                                   np.arange(len(us)) * h, np.array(us)[:, None]))
    return out


_STEP_CACHE: dict = {}


def _rk4_step(model: CasadiModel, mode: str) -> ca.Function:
    key = (id(model), mode)
    if key not in _STEP_CACHE:
        f = _sx(model.f(mode))
        x = ca.SX.sym("x", model.nx)
        u = ca.SX.sym("u", model.nu)
        p = ca.SX.sym("p", model.np)
        h = ca.SX.sym("h")
        k1 = f(x, u, p)
        k2 = f(x + h / 2 * k1, u, p)
        k3 = f(x + h / 2 * k2, u, p)
        k4 = f(x + h * k3, u, p)
        _STEP_CACHE[key] = ca.Function("rk4", [x, u, p, h], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    return _STEP_CACHE[key]
