"""One launch problem, stated and solved: the general API's entry point.

`make_spec` states a launch problem on testbed's default grid;
`solve_launch` solves it globally (`testbed.optimal.globalize`), embeds the
suffix sequence's solution, and verifies the result by forward simulation and
an energy audit.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from typing import Sequence


from testbed.errors import SolverError
from testbed.model import CasadiModel, load_model
from testbed.optimal.audit import energy_audit
from testbed.optimal.globalize import optimize, suffix_spec
from testbed.optimal.problem import Collocation, OcpSpec, check_horizon, params_vector
from testbed.optimal.transcription import Ocp, Solution
from testbed.optimal.simulate import replay as _replay
from testbed.optimal.simulate import verify

#: the free-t_f experiment's default upper bound on t_f [s] (paper Sec. IV-C)
DEFAULT_TF_MAX = 0.5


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
    if tf is not None:
        check_horizon(tf, "t_f")
    H = check_horizon(horizon if horizon is not None else (tf if tf is not None else tf_max), "t_f (or t_f max)")
    col = collocation if collocation is not None else default_collocation(sequence, H)
    return OcpSpec(tuple(sequence), tf=tf, tf_max=tf_max, q0=q0, direction=direction, collocation=col)


def _optimize_task(args):
    """Worker: globalized solve of one spec (None if no start converged)."""
    model_dir, spec, pv, n_starts = args
    model = load_model(model_dir)
    try:
        return optimize(model, spec, params=pv, n_starts=n_starts)
    except SolverError:
        return None


def solve_launch(model: CasadiModel, spec: OcpSpec, params=None, n_starts: int = 12,
                 check: bool = True, replay: bool = False, ocp: Ocp | None = None,
                 workers: int = 1, hysteresis_model: CasadiModel | None = None,
                 refine: bool = True) -> Solution:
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
        Rollout starts per problem (see `testbed.optimal.globalize`).
    check : bool
        Simulate and store ``info["simulation"]`` (mismatch of v(t_f)).
    replay : bool
        Also replay with hysteresis and uncompensated delays (``info["replay"]``).
    hysteresis_model : CasadiModel, optional
        The same configuration compiled with ``hysteresis=True``, for the replay.
    refine : bool
        Refine the mesh until the objective changes by < 0.05 %, the forward
        simulation agrees within 0.1 % and the path bounds hold in the 1 kHz
        simulation within 0.1 % (`testbed.optimal.refine`); the record is
        ``info["discretization"]``.
    workers : int
        1 (default): everything in this process; 2: the suffix baseline runs
        in a second process (which loads the saved model).  Measured
        no faster on the shared 2-core machine (process start, recompiling),
        so it is opt-in.

    Raises
    ------
    SolverError
        No start converged.

    Examples
    --------
    >>> from testbed.compiler import compile_file
    >>> model = compile_file("configs/bsa.tb", params="calibrated")   # doctest: +SKIP
    >>> sol = solve_launch(model, make_spec(("BRK", "SEA"), tf=1.0))  # doctest: +SKIP
    """
    baseline, sol = None, None
    if len(spec.sequence) > 1 and workers > 1:
        # the suffix on the second core while this one runs the sequence's own starts
        sub = suffix_spec(spec)
        with ProcessPoolExecutor(max_workers=1) as pool:
            fut = pool.submit(_optimize_task, (str(model.saved_copy()), sub,
                                               None if params is None else params_vector(model, params),
                                               n_starts))
            try:
                sol = optimize(model, spec, params=params, ocp=ocp, n_starts=n_starts, suffixes=False,
                               refine=refine)
            except SolverError:
                sol = None
            baseline = fut.result()
        if baseline is not None and (sol is None or sol.objective < baseline.objective - 1e-6):
            fixed = optimize(model, spec, params=params, ocp=ocp, baseline=baseline, n_starts=0, ladder=False,
                             refine=refine)
            if sol is None or fixed.objective > sol.objective:
                fixed.info["starts"] = (sol.info.get("starts", []) if sol else []) + fixed.info["starts"]
                sol = fixed
    if sol is None:
        sol = optimize(model, spec, params=params, ocp=ocp, baseline=baseline, n_starts=n_starts, refine=refine)
    if check:
        if "simulation" not in sol.info:  # the mesh refinement has simulated the final grid already
            sol.info["simulation"] = verify(model, sol)
        sol.info["energy"] = energy_audit(model, sol)
    if replay:
        sol.info["replay"] = _replay(model, sol, hysteresis_model=hysteresis_model)
    return sol
