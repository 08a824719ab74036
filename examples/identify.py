"""From hardware back to the model, on a synthetic "measured" run.

    python examples/identify.py [--out identify_results]

1. The truth: the BSA with the `calibrated` set (J_l = 0.052 kg m^2), Bouc-Wen
   hysteresis and the library's switch delays (22 ms brake, 23 ms clutch).
2. "Measured" runs: the paper's identification experiments (Sec. III-D) --
   the link dropped from pi/2 and caught, the brake engaged on a slow motor
   ramp, loading cycles of the held spring -- replayed on the truth, plus
   encoder noise of 1e-3 rad and 1 % torque-sensor noise.
3. The fit from the wrong starting set (`paper`, J_l = 0.52 kg m^2, friction,
   hysteresis and delays off), with standard errors and correlations.
4. The fitted parameter set as YAML (``--params fitted.yaml`` takes it) and a
   plot of measured (solid) against fitted (dotted).

The same from the command line: ``testbed experiment delay configs/bsa.tb -o plan.csv``,
run the plan on the hardware, then ``testbed identify configs/bsa.tb --data log.csv
--fit L.L,L.tau_C,L.d,S.alpha,B.delay_engage,C.delay_engage -o fitted.yaml --plot fit.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from testbed import compile_file
from testbed.compiler.parser import read_source
from testbed.identify.compare import compare
from testbed.identify.data import write_run
from testbed.identify.fit import fit, library_bounds, write_parameter_set
from testbed.identify.plans import plan, synthetic_run
from testbed.identify.plot import plot_comparisons

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "bsa.tb"
FIT = ["L.L", "L.tau_C", "L.d", "S.alpha", "B.delay_engage", "C.delay_engage"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="identify_results", help="output folder")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    # 1. the truth, and 2. its "measured" runs (written as the CSV a logger would give)
    truth_model = compile_file(CONFIG, params="calibrated", hysteresis=True)
    truth = truth_model.p0()
    runs = [synthetic_run(truth_model, plan(truth_model, "delay", truth), truth, seed=1),
            synthetic_run(truth_model, plan(truth_model, "hysteresis", truth, cycles=2), truth, seed=2)]
    for run in runs:
        write_run(run, truth_model, out / f"{run.path.split(':')[-1]}_run.csv", comments=run.notes)

    # 3. fit from the `paper` set with friction, hysteresis and delays off
    model = compile_file(CONFIG, params="paper", hysteresis=True)
    p0 = model.p0(**{"L.tau_C": 0.36, "L.d": 0.05, "S.alpha": 0.05, "B.delay_engage": 0.015,
                     "C.delay_engage": 0.030})
    before = [compare(model, r, p0) for r in runs]
    res = fit(model, runs, FIT, p0=p0, bounds=library_bounds(model, read_source(CONFIG), str(CONFIG)))
    units = {p.name: p.unit for p in model.parameters}
    print(res.format(units))
    print("\nparameter         truth     estimate   error / std error")
    for name, est, se in zip(res.names, res.estimate, res.std_error):
        true = truth[model.param_index(name)]
        print(f"{name:<16} {true:9.5g}  {est:11.5g}  {(est - true) / se:+6.2f}")
    for r, b in zip(runs, before):
        print(f"{r.path}: RMS q before {b.rms.get('q', float('nan')):.4f} rad")

    # 4. the identified model: a parameter set, and measured vs fitted
    yaml_path = write_parameter_set(model, res.p, out / "fitted.yaml", read_source(CONFIG), str(CONFIG),
                                    fitted=FIT, doc="identified by examples/identify.py")
    fitted_model = compile_file(CONFIG, params=str(yaml_path), hysteresis=True)
    after = [compare(fitted_model, r) for r in runs]
    for r, a in zip(runs, after):
        print(f"{r.path}: RMS after the fit " + ", ".join(f"{c} {v:.4g}" for c, v in a.rms.items()))
    plot_comparisons(fitted_model, after, out / "fit.png", labels=["delay experiment (fitted)",
                                                                   "hysteresis experiment (fitted)"])
    print(f"wrote {yaml_path} and {out / 'fit.png'}")


if __name__ == "__main__":
    main()
