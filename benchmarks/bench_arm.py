"""Arm speed (issue 11): compile against the import floor, compile growth with joints,
and the certified throw.

Run:  python benchmarks/bench_arm.py [--repeats N] [--max-joints 4] [--skip-throw]
Prints medians over repeats.  Targets: compile of configs/arm2_bsa.tb (16 modes) at most
2 s above `python -c "import testbed"`; a three-joint BSA arm (64 modes) under 10 s;
one certified throw of arm2_bsa.tb with two switches per joint (event orders included)
under 15 s.  The plain baseline of the throw is a single-start solve of one event order
from the default guess, in the same process.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NAMES = ["shoulder", "elbow", "wrist", "finger", "tip"]


def arm_text(n: int) -> str:
    lines = [f"joint {NAMES[0]}: M-S-B-C-L"]
    lines += [f"joint {NAMES[k]}: M-S-B-C-L on {NAMES[k - 1]}" for k in range(1, n)]
    return "\n".join(lines) + "\n"


def wall(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
    return time.perf_counter() - t


def bench_compile(repeats: int, max_joints: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        floor, full = [], []
        for k in range(repeats):
            floor.append(wall([sys.executable, "-c", "import testbed"]))
            full.append(wall([sys.executable, "-m", "testbed", "compile", "configs/arm2_bsa.tb", "-o", f"{tmp}/o{k}",
                              "--force"]))
    f, c = statistics.median(floor), statistics.median(full)
    print(f"import floor  python -c 'import testbed'             median {f:.3f} s")
    print(f"compile       testbed compile configs/arm2_bsa.tb -o  median {c:.3f} s")
    print(f"compile adds  {c - f:.3f} s to the floor (target <= 2 s)")
    print("\ncold compile by number of BSA joints (fresh process each, import excluded; median):")
    print(f"{'joints':>6} {'modes':>6} {'states':>6} {'median [s]':>11}")
    for n in range(1, max_joints + 1):
        code = ("import time, testbed\nt = time.perf_counter()\n"
                f"m = testbed.compile_text({arm_text(n)!r})\n"
                "print(time.perf_counter() - t, len(m.modes), m.nx)")
        runs = []
        for _ in range(max(3, repeats // 2) if n < 4 else 1):
            out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                 cwd=ROOT).stdout.split()
            runs.append(float(out[0]))
        print(f"{n:>6} {out[1]:>6} {out[2]:>6} {statistics.median(runs):>11.3f}")


def bench_throw(repeats: int) -> None:
    sys.path.insert(0, str(ROOT))
    from testbed.compiler import compile_file
    from testbed.optimal.ocp import Collocation, OcpSpec, build_ocp
    from testbed.optimal.throw import ThrowSpec, interleavings, rest_state, solve_throw, with_objective

    model = compile_file(ROOT / "configs/arm2_bsa.tb", params="calibrated")
    print("\ncertified throw of configs/arm2_bsa.tb (calibrated, t_f = 0.6 s, 10 intervals per phase, "
          "3 rollout starts per event order; build included, fresh OCP cache per run):")
    print(f"{'joints x switches':>18} {'orders':>6} {'phases':>6} {'median [s]':>11} {'tip speed':>10} "
          f"{'refined [s]':>11} {'refined':>8}")
    from testbed.compiler import compile_text

    one = compile_text("joint shoulder: M-S-B-C-L\nshoulder.L: Link(L = 0.052 kg*m^2, length = 0.4 m)\n",
                       params="calibrated")
    cases = [
        ("1 x 1", one, (("shoulder", ("BRK", "SEA")),)),
        ("2 x 1", model, (("shoulder", ("BRK", "SEA")), ("elbow", ("BRK", "SEA")))),
        ("2 x 2", model, (("shoulder", ("STG", "BRK", "SEA")), ("elbow", ("STG", "BRK", "SEA")))),
    ]
    for label, m, seqs in cases:
        runs = {}
        for refine in (False, True):  # the screening grid only, then with the best order mesh-refined
            times, value = [], None
            for _ in range(repeats):
                t = time.perf_counter()
                res = solve_throw(m, ThrowSpec(seqs, tf=0.6, intervals=10), n_starts=3, refine=refine)
                times.append(time.perf_counter() - t)
                value = res.objective
            runs[refine] = (statistics.median(times), value)
        n_orders = len(interleavings(dict(seqs)))
        print(f"{label:>18} {n_orders:>6} {len(interleavings(dict(seqs))[0].sequence):>6} "
              f"{runs[False][0]:>11.2f} {runs[False][1]:>10.4f} {runs[True][0]:>11.2f} {runs[True][1]:>8.4f}")
    # plain baseline: one event order, one start from the default guess
    seqs = dict(cases[1][2])
    il = interleavings(seqs)[0]
    omodel = with_objective(model, ThrowSpec(tuple(seqs.items()), tf=0.6).objective)
    x0 = rest_state(model)
    times, values = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        ocp = build_ocp(omodel, OcpSpec(il.sequence, tf=0.6, collocation=Collocation(intervals=10),
                                        objective="throw_objective", x0=tuple(x0)))
        sol = ocp.solve(raise_on_failure=False)
        times.append(time.perf_counter() - t)
        values.append(sol.objective)
    print(f"plain baseline: one order ({' -> '.join(il.sequence)}), one start: median {statistics.median(times):.2f} s, "
          f"tip speed {values[-1]:.4f} ({sol.status}; no simulation check, no audit)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--max-joints", type=int, default=3)
    ap.add_argument("--skip-throw", action="store_true")
    args = ap.parse_args()
    bench_compile(args.repeats, args.max_joints)
    if not args.skip_throw:
        bench_throw(max(1, args.repeats // 2))


if __name__ == "__main__":
    main()
