"""Mode-sequence search: enumeration vs the relaxed method; explore throughput.

Run:  python benchmarks/bench_search.py [--quick]
Targets (issue 4): search at t_f = 1 s with up to 3 phases on the BSA under 2 minutes on
2 cores.  Prints wall times, the best sequences, and explore's OCPs per second with 1 and
2 workers.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

THREE_SWITCHES = "M-B-S-B-C-L"  # a BSA with a motor brake: 3 switches, 8 modes


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="2 phases instead of 3")
    args = ap.parse_args()
    phases = 2 if args.quick else 3

    from testbed.compiler import compile_text
    from testbed.sequences.relaxed import relaxed_sequence
    from testbed.sequences.search import format_table, search

    # the three-switch chain has 8 modes: 456 sequences up to 3 phases, so it runs with 2 (64)
    cases = [("BSA", (ROOT / "configs/bsa.tb").read_text(), phases), ("3 switches", THREE_SWITCHES, 2)]
    print(f"{'chain':<12} {'method':<12} {'sequences':>9} {'best':<22} {'v [rad/s]':>9} {'wall [s]':>9}")
    for name, source, phases in cases:
        model = compile_text(source, name, params="calibrated")
        t = time.perf_counter()
        res = search(model, tf=1.0, max_phases=phases, workers=2, source=source, params_set="calibrated")
        t_enum = time.perf_counter() - t
        print(f"{name:<12} {'enumerate':<12} {len(res.rows):>9} {res.best.label:<22} {res.best.objective:>9.4f} {t_enum:>9.1f}")
        t = time.perf_counter()
        try:
            rel = relaxed_sequence(model, tf=1.0, max_phases=phases)
            t_rel = time.perf_counter() - t
            label = "→".join(rel.sequence)
            print(f"{name:<12} {'relaxed':<12} {len(rel.info.get('resolved', {})):>9} {label:<22} {rel.objective:>9.4f} {t_rel:>9.1f}"
                  f"   (relaxed value {rel.relaxed_objective:.3f}; {100 * (rel.objective / res.best.objective - 1):+.2f} % vs enumeration)")
        except Exception as exc:  # report, do not hide
            print(f"{name:<12} {'relaxed':<12} failed: {exc}")
        if name == "BSA":
            print(format_table(res, limit=8))

    # explore throughput
    from testbed.studies.explore import load_study, run_study

    study_text = f"""
name: throughput
params: calibrated
configs:
  SEA: {ROOT / 'configs/sea.tb'}
parameters:
  S.K: "8:22:2"
experiments:
  - tf: [0.5]
sequences:
  SEA: [[SEA]]
"""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.yaml"
        path.write_text(study_text)
        for workers in (1, 2):
            study = load_study(path, output=Path(tmp) / f"w{workers}.csv")
            t = time.perf_counter()
            run_study(study, workers=workers, progress=False)
            wall = time.perf_counter() - t
            print(f"explore: {len(study.points)} OCPs with {workers} worker(s): {wall:.1f} s, {len(study.points) / wall:.2f} OCPs/s")


if __name__ == "__main__":
    main()
