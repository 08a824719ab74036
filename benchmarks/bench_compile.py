"""Compile speed: whole-process `testbed compile` against the import floor, and growth with switches.

Run:  python benchmarks/bench_compile.py [--repeats N]
Prints medians over repeats.  Targets (issue 2): compile adds < 1 s to
`python -c "import testbed"`; a chain with 4 switches (16 modes) < 5 s.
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

CHAINS = {
    0: "M-S-L\nL: Link(a = rigid)",
    1: "M-S-C-L",
    2: "M-S-B-C-L",
    3: "M-S-B-C-S-C-L\nS2: Spring(input = b)",
    4: "M-S-B-C-S-B-C-L\nS2: Spring(input = b)",
    5: "M-S-B-C-S-B-C-S-C-L\nS2: Spring(input = b)\nS3: Spring(input = b)",
}


def wall(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        floor, full = [], []
        for k in range(args.repeats):
            floor.append(wall([sys.executable, "-c", "import testbed"]))
            full.append(wall([sys.executable, "-m", "testbed", "compile", str(ROOT / "configs/bsa.tb"), "-o", f"{tmp}/o{k}", "--force"]))
    f, c = statistics.median(floor), statistics.median(full)
    print(f"import floor  python -c 'import testbed'        median {f:.3f} s")
    print(f"compile       testbed compile configs/bsa.tb -o  median {c:.3f} s")
    print(f"compile adds  {c - f:.3f} s to the floor (target < 1 s), ratio {c / f:.2f}x")

    print("\ncold compile time by number of switches (fresh process each, import excluded; median):")
    print(f"{'switches':>8} {'modes':>6} {'bodies':>6} {'median [s]':>11}")
    for n, text in CHAINS.items():
        code = (
            "import time, testbed\n"
            "t = time.perf_counter()\n"
            f"m = testbed.compile_text({text!r})\n"
            "print(time.perf_counter() - t, len(m.modes), len(m.bodies))"
        )
        runs = []
        for _ in range(max(3, args.repeats // 2)):
            out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.split()
            runs.append(float(out[0]))
        print(f"{n:>8} {out[1]:>6} {out[2]:>6} {statistics.median(runs):>11.3f}")

if __name__ == "__main__":
    main()
