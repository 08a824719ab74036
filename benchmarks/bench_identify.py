"""Identification speed: the fit's method against finite differences, and growth with runs.

Run:  python benchmarks/bench_identify.py [--repeats N]

The problem (issue 12's target): fit four parameters (L.L, L.tau_C, L.d,
C.delay_engage) to one 1-second run at 1 kHz -- the first second of the
`delay` experiment (the link dropped from pi/2 and caught), "measured" on
the calibrated BSA with 1e-3 rad encoder and 1 % torque noise -- starting
from the `paper` set (J_l = 0.52).  Target: under 30 s on the 2-core machine.

Compared, in the same process and from the same start:
  * casadi   scipy least_squares (trf) with the exact Jacobian from CasADi
             forward sensitivities of the replay (what `testbed.identify.fit` uses);
  * 2-point  the same with scipy's finite-difference Jacobian (one extra
             simulation per parameter per iteration; the delays' derivative is
             then a difference across the sample-interval structure).
Then the CasADi method on 1, 2 and 4 runs (the same experiment, other noise).
Prints medians over repeats.
"""

from __future__ import annotations

import argparse
import statistics
import time

from testbed import compile_text
from testbed.identify.data import Run
from testbed.identify.fit import fit, library_bounds
from testbed.identify.plans import plan, synthetic_run
from testbed.identify.replay import Replayer

BSA = "M-S-B-C-L"
NAMES = ["L.L", "L.tau_C", "L.d", "C.delay_engage"]


def one_second(run: Run) -> Run:
    n = 1001
    return Run(run.path, run.t[:n], run.u[:n], {k: v[:n] for k, v in run.commands.items()},
               {k: v[:n] for k, v in run.measured.items()}, run.rate, run.notes)


def runs_of(count: int) -> list[Run]:
    truth = compile_text(BSA, params="calibrated")
    p = truth.p0()
    pl = plan(truth, "delay", p)
    return [one_second(synthetic_run(truth, pl, p, channels=("theta", "q", "phi_S", "tau_s_S"), seed=s))
            for s in range(count)]


def timed_fit(model, runs, jacobian: str) -> tuple[float, object]:
    p0 = model.p0(**{"L.tau_C": 0.36, "L.d": 0.05, "C.delay_engage": 0.030})
    t = time.perf_counter()
    res = fit(model, runs, NAMES, p0=p0, bounds=library_bounds(model, BSA), jacobian=jacobian,
              replayer=Replayer(model))
    return time.perf_counter() - t, res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    model = compile_text(BSA, params="paper")
    truth = compile_text(BSA, params="calibrated").p0()
    runs = runs_of(4)

    rep = Replayer(model)
    p = model.p0()
    rep.replay(runs[0], p)  # build the graph once
    sims = []
    for _ in range(5):
        t = time.perf_counter()
        rep.replay(runs[0], p, channels=tuple(runs[0].measured))
        sims.append(time.perf_counter() - t)
    sens = []
    for _ in range(5):
        t = time.perf_counter()
        rep.sensitivities(runs[0], p, NAMES, tuple(runs[0].measured))
        sens.append(time.perf_counter() - t)
    print(f"one replay of a 1 s run (1001 samples): {1e3 * statistics.median(sims):.1f} ms; "
          f"replay + sensitivities for {len(NAMES)} parameters: {1e3 * statistics.median(sens):.1f} ms")

    print(f"\n{'method':<9} {'runs':>4} {'wall [s]':>9} {'iterations':>10} {'simulations':>11} "
          f"{'s/iteration':>11}  estimates (truth " + ", ".join(f"{truth[model.param_index(n)]:.4g}" for n in NAMES) + ")")
    for method, counts in (("casadi", (1, 2, 4)), ("2-point", (1, 4))):
        for k in counts:
            walls, res = [], None
            for _ in range(args.repeats):
                w, res = timed_fit(model, runs[:k], method)
                walls.append(w)
            wall = statistics.median(walls)
            iters = res.iterations if method == "casadi" else res.evaluations
            print(f"{method:<9} {k:>4} {wall:>9.2f} {res.iterations:>10} {res.evaluations:>11} "
                  f"{wall / max(iters, 1):>11.3f}  " + ", ".join(f"{v:.4g}" for v in res.estimate)
                  + f"  [{res.status[:30]}]")
    print("\n(2-point: 'iterations' counts scipy's Jacobian evaluations, each one simulation per parameter; "
          "s/iteration is per residual evaluation there)")


if __name__ == "__main__":
    main()
