"""Compile the BSA, find its fastest launch, check it, export it, plot it.

    python examples/launch.py [--params calibrated] [--out results]

The same as ``testbed solve configs/bsa.tb --sequence BRK,SEA --tf 1.0
--params calibrated --csv ... --plot ...``, written against the Python API.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from testbed import compile_file
from testbed.optimal.launch import make_spec, solve_launch
from testbed.report.plots import plot_solution
from testbed.report.writers import write_csv, write_json, write_mat

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="calibrated", help="parameter set (paper | calibrated)")
    ap.add_argument("--out", default="launch_results", help="output folder")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    # 1. the model: M-S-B-C-L with the library's parameters
    model = compile_file(ROOT / "configs" / "bsa.tb", params=args.params)
    print(f"{model.name}: x = [{', '.join(model.state_names)}], modes {model.mode_names}")

    # 2. experiment 1 at t_f = 1 s: load the spring braked, then release (BRK -> SEA);
    #    solve_launch also solves SEA-only first and never returns less than it
    spec = make_spec(("BRK", "SEA"), tf=1.0, model=model)  # the grid `testbed solve` uses
    # the open-loop replays: with Bouc-Wen spring hysteresis (the same file compiled with it)
    # and with the switch delays left uncompensated
    hysteretic = compile_file(ROOT / "configs" / "bsa.tb", params=args.params, hysteresis=True)
    sol = solve_launch(model, spec, replay=True, hysteresis_model=hysteretic)
    # the comparison solved the same way (mesh-refined, = `testbed solve --sequence SEA --tf 1`):
    # sol.info["baseline"] is SEA-only on the starting grid, unrefined (5.879 against 5.887 rad/s
    # calibrated), which had made the BSA's advantage look three times as large
    sea = solve_launch(model, make_spec(("SEA",), tf=1.0, model=model))
    print(f"BRK->SEA, t_f = 1 s: q_dot(t_f) = {sol.final_velocity:.4f} rad/s, "
          f"brake released at {sol.switch_times[0]:.3f} s; "
          f"SEA-only, solved the same way: {sea.final_velocity:.4f} rad/s "
          f"({sol.final_velocity - sea.final_velocity:+.4f})")
    print(f"  forward simulation differs by {100 * sol.info['simulation']['mismatch']:.3f} %; "
          f"open-loop on hardware: {-sol.info['replay']['hysteresis_loss']:+.3f} rad/s from spring hysteresis, "
          f"{-sol.info['replay']['delay_loss']:+.3f} rad/s if the switch delays were not compensated")

    # 3. outputs: 1 kHz trajectory with delay-compensated brake/clutch commands
    write_csv(model, sol, out / "bsa_tf1.csv")
    write_mat(model, sol, out / "bsa_tf1.mat")
    write_json(sol, out / "bsa_tf1.json")
    plot_solution(model, sol, out / "bsa_tf1.png")

    # 4. experiment 2 at q0 = 30 deg: free t_f <= 0.5 s, STG -> SEA, fall direction
    sol2 = solve_launch(model, make_spec(("STG", "SEA"), tf_max=0.5, q0=math.radians(30), model=model))
    print(f"STG->SEA from q0 = 30 deg: q_dot(t_f) = {sol2.final_velocity:.3f} rad/s at t_f = {sol2.tf:.3f} s, "
          f"switch at {sol2.switch_times[0]:.3f} s")
    plot_solution(model, sol2, out / "bsa_q0_30.png")
    print(f"wrote {out}/")


if __name__ == "__main__":
    main()
