"""Energy audit of a solution: where the motor's work went.

    motor work = Δ(kinetic + spring + gravity energy) + friction losses + impact losses

Powers come from the model's ``power`` Function, energies from ``outputs``; the
integrals run over the collocation polynomials of each phase (a fine grid,
trapezoid rule), and the impact loss at each phase boundary is the kinetic
energy the plastic impact removes, ``E_kin(x-) - E_kin(x+)``.
"""

from __future__ import annotations

import numpy as np

from testbed.model import CasadiModel


def energy_audit(model: CasadiModel, solution, points_per_second: int = 4000) -> dict:
    """Return the energy balance of `solution` (all values in J).

    Keys: motor_work, delta_kinetic, delta_potential, friction_loss, impact_loss
    (total) and impact_losses (per boundary), residual, relative_residual.

    Examples
    --------
    >>> import testbed                                                   # doctest: +SKIP
    >>> from testbed.optimal.launch import make_spec, solve_launch      # doctest: +SKIP
    >>> model = testbed.compile_file("configs/bsa.tb")                   # doctest: +SKIP
    >>> sol = solve_launch(model, make_spec(("BRK", "SEA"), tf=1.0))     # doctest: +SKIP
    >>> abs(energy_audit(model, sol)["relative_residual"]) < 0.01        # doctest: +SKIP
    True
    """
    p = np.asarray(solution.params, dtype=float)
    power = model.functions["power"]
    outputs = model.functions["outputs"]
    starts = np.concatenate([[0.0], np.cumsum(solution.durations)])

    def energies(x, u=0.0):
        out = outputs(x, u, p)
        return float(out[2]), float(out[3])

    w_motor = w_fric = 0.0
    for k, dur in enumerate(solution.durations):
        if dur <= 0:
            continue
        n = max(200, int(points_per_second * dur))
        eps = 1e-9 * max(dur, 1.0)
        t = np.linspace(starts[k] + eps, starts[k + 1] - eps, n)
        X, U, _ = solution.sample(t)
        locked = model.mode(solution.sequence[k]).motor_locked
        U = np.zeros((n, model.nu)) if locked else np.asarray(U, dtype=float).reshape(n, -1)
        # every sample in one call (`map`), the same arithmetic as one call per sample
        a, b = power.map(n)(np.asarray(X).T, U.T, p)
        pm, pf = np.array(a).ravel(), np.array(b).ravel()
        w_motor += float(np.trapezoid(pm, t))
        w_fric += float(np.trapezoid(pf, t))
    phases = solution.phases
    impact = []
    for k in range(1, len(phases)):
        before = energies(phases[k - 1].x[-1])[0]
        after = energies(phases[k].x[0])[0]
        impact.append({"entering": phases[k].mode, "time": float(starts[k]), "loss": before - after})
    e0k, e0p = energies(phases[0].x[0])
    efk, efp = energies(phases[-1].x[-1])
    impact_total = sum(i["loss"] for i in impact)
    residual = w_motor - (efk - e0k) - (efp - e0p) - w_fric - impact_total
    scale = max(abs(w_motor), abs(efk - e0k) + abs(efp - e0p) + w_fric + abs(impact_total), 1e-9)
    return {
        "motor_work": w_motor,
        "delta_kinetic": efk - e0k,
        "delta_potential": efp - e0p,
        "friction_loss": w_fric,
        "impact_loss": impact_total,
        "impact_losses": impact,
        "residual": residual,
        "relative_residual": abs(residual) / scale,
    }
