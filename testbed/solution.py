"""Outputs a researcher uses: 1 kHz trajectory table (CSV and MATLAB .mat),
JSON summary, and plots in the paper's style (matplotlib, Agg backend).

The `Solution` dataclass itself lives in `testbed.ocp` (it is what
`Ocp.solve` returns) and is re-exported here.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from testbed.model import CasadiModel
from testbed.ocp import Solution, split_outputs

__all__ = ["Solution", "trajectory_table", "write_csv", "write_mat", "summary", "write_json",
           "plot_solution", "write_reproduction"]

#: background colours per mode (paper Fig. exp2: yellow STG, turquoise SEA)
MODE_COLOURS = {"STG": "#fff2a8", "SEA": "#b8ece6", "BRK": "#f6c9c9", "DEC": "#dddddd"}
_EXTRA = ["#d8d0f0", "#cfe8c4", "#f3dcc0"]


def _mode_colour(mode: str, i: int) -> str:
    return MODE_COLOURS.get(mode, _EXTRA[i % len(_EXTRA)])


def trajectory_table(model: CasadiModel, sol: Solution, rate: float = 1000.0) -> dict:
    """The trajectory resampled at `rate` Hz (collocation polynomials).

    Columns: ``t``, ``mode`` (phase mode name), ``cmd_<switch>`` (1 engaged,
    0 released; edges moved earlier by the switch's engagement delay so that
    engagement happens at the optimal switching time), the states, ``phi_<s>``,
    the controls, ``tau_s_<s>``, ``lambda_<i>`` (constraint torques of the
    active mode, 0 for absent rows), ``E_kin``, ``E_pot``.
    """
    n = int(math.floor(sol.tf * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    X, U, P = sol.sample(t)
    p = sol.params
    cols: dict = {"t": t, "mode": [sol.sequence[i] for i in P]}
    val = dict(zip(model.param_names, p))
    engaged = [set(model.mode(m).engaged) for m in sol.sequence]
    for sw in model.switches:
        delay = float(val[sw.delay]) if sw.delay else 0.0
        Pd = sol.phase_index(np.minimum(t + delay, sol.tf))
        cols[f"cmd_{sw.name}"] = np.array([1 if sw.name in engaged[i] else 0 for i in Pd])
    for i, name in enumerate(model.state_names):
        cols[name] = X[:, i]
    out = model.functions["outputs"].map(n)
    phi, tau, ekin, epot = split_outputs(model, out(X.T, U.T, p))
    phi, tau = np.array(phi).reshape(-1, n), np.array(tau).reshape(-1, n)
    for s, spring in enumerate(model.springs):
        cols[f"phi_{spring.name}"] = phi[s]
    for j, name in enumerate(model.control_names):
        cols[name] = U[:, j]
    for s, spring in enumerate(model.springs):
        cols[f"tau_s_{spring.name}"] = tau[s]
    nl = max((len(m.constraint_matrix) for m in model.modes), default=0)
    lam = np.zeros((n, nl))
    for ph, mode in enumerate(sol.sequence):
        idx = np.where(P == ph)[0]
        if len(idx) == 0 or nl == 0:
            continue
        f = model.lam(mode).map(len(idx))
        L = np.array(f(X[idx].T, U[idx].T, p)).reshape(-1, len(idx))
        lam[idx, :L.shape[0]] = L.T
    for i in range(nl):
        cols[f"lambda_{i + 1}"] = lam[:, i]
    cols["E_kin"] = np.array(ekin).ravel()
    cols["E_pot"] = np.array(epot).ravel()
    return cols


def write_csv(model: CasadiModel, sol: Solution, path: str | Path, rate: float = 1000.0) -> Path:
    """Write `trajectory_table` as CSV (header row, one sample per line)."""
    cols = trajectory_table(model, sol, rate)
    path = Path(path)
    names = list(cols)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(len(cols["t"])):
            w.writerow([cols[k][i] if k == "mode" else
                        (int(cols[k][i]) if k.startswith("cmd_") else f"{float(cols[k][i]):.9g}")
                        for k in names])
    return path


def write_mat(model: CasadiModel, sol: Solution, path: str | Path, rate: float = 1000.0) -> Path:
    """The same trajectory as a MATLAB .mat file (column vectors plus metadata)."""
    from scipy.io import savemat

    cols = trajectory_table(model, sol, rate)
    modes = list(sol.sequence)
    data = {k: (np.array([modes.index(m) + 1 for m in v], dtype=float)[:, None] if k == "mode"
                else np.asarray(v, dtype=float)[:, None]) for k, v in cols.items()}
    data["mode_names"] = np.array(modes, dtype=object)
    data["durations"] = np.array(sol.durations, dtype=float)
    data["switch_times"] = np.array(sol.switch_times, dtype=float)
    data["final_velocity"] = float(sol.final_velocity)
    savemat(str(path), data, oned_as="column")
    return Path(path)


def summary(sol: Solution) -> dict:
    """JSON-ready summary: status, objective, velocities, durations, effort, checks."""
    sim = sol.info.get("simulation", {})
    return {
        "model": sol.model_name,
        "sequence": list(sol.sequence),
        "status": sol.status,
        "objective": sol.objective,
        "final_link_velocity": sol.final_velocity,
        "direction": sol.spec.objective_direction,
        "tf": sol.tf,
        "tf_fixed": sol.spec.tf is not None,
        "q0_rad": sol.spec.q0,
        "phase_durations": list(map(float, sol.durations)),
        "switch_times": list(map(float, sol.switch_times)),
        "iterations": sol.iterations,
        "iterations_total": sol.info.get("iterations_total", sol.iterations),
        "wall_time": sol.info.get("wall_time_total", sol.wall_time),
        "wall_time_best_start": sol.wall_time,
        "simulation_mismatch": sim.get("mismatch"),
        "simulation": sim,
        "replay": sol.info.get("replay"),
        "energy": sol.info.get("energy"),
        "starts": sol.info.get("starts", []),
    }


def write_json(sol: Solution, path: str | Path) -> Path:
    Path(path).write_text(json.dumps(summary(sol), indent=2, default=float) + "\n")
    return Path(path)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade(ax, sol: Solution):
    t0 = 0.0
    for i, (mode, T) in enumerate(zip(sol.sequence, sol.durations)):
        if T > 0:
            ax.axvspan(t0, t0 + T, color=_mode_colour(mode, i), alpha=0.7, lw=0, label=mode)
        t0 += T


def plot_solution(model: CasadiModel, sol: Solution, path: str | Path) -> Path:
    """Paper-style figure: θ and q; φ; θ̇ and q̇; energies; mode as background."""
    plt = _plt()
    cols = trajectory_table(model, sol, 1000.0)
    t = cols["t"]
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.4))
    th = model.state_names[0]
    q = model.state_names[model.link_angle_index]
    qd = model.state_names[model.link_velocity_index]
    for ax in axes:
        _shade(ax, sol)
    axes[0].plot(t, cols[th], "r", label=r"$\theta$")
    axes[0].plot(t, cols[q], "b", label=r"$q$")
    axes[0].set_ylabel("angle [rad]")
    for s in model.springs:
        axes[1].plot(t, cols[f"phi_{s.name}"], "k", label=rf"$\phi_{{{s.name}}}$")
    axes[1].set_ylabel(r"$\phi$ [rad]")
    u = cols[model.control_names[0]] if model.motor_source == "velocity" else cols.get(f"{th}_dot", t * 0)
    axes[2].step(t, u, "r", where="post", label=r"$\dot\theta$")
    axes[2].plot(t, cols[qd], "b", label=r"$\dot q$")
    axes[2].set_ylabel("velocity [rad/s]")
    axes[3].plot(t, cols["E_kin"], "b", label=r"$E_k$")
    axes[3].plot(t, cols["E_pot"], "g", label=r"$E_p$")
    axes[3].set_ylabel("energy [J]")
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.set_xlim(0, max(sol.tf, 1e-3))
        ax.grid(alpha=0.3)
        h, lab = ax.get_legend_handles_labels()
        uniq = dict(zip(lab, h))
        ax.legend(uniq.values(), uniq.keys(), fontsize=7, loc="best")
    fig.suptitle(f"{sol.model_name} {'→'.join(sol.sequence)}: v(t_f) = {sol.final_velocity:.3f} rad/s")
    fig.tight_layout()
    fig.savefig(str(path), dpi=120)
    plt.close(fig)
    return Path(path)


def plot_sweep(results: Sequence, path: str | Path, xlabel: str, xscale: float = 1.0,
               paper: Sequence[tuple] = (), title: str = "") -> Path:
    """Final velocity over a sweep for several `SweepResult`s (exp1_stat / exp2_stat)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for r, style in zip(results, ("o-", "s--", "^-.", "d:")):
        ax.plot(np.array(r.values) * xscale, r.objectives, style, label="→".join(r.sequence))
    for x, y, lab in paper:
        ax.plot([x], [y], "k*", ms=10)
        ax.annotate(lab, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(r"$\dot q(t_f)$ [rad/s]")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path), dpi=120)
    plt.close(fig)
    return Path(path)


def plot_energy(model: CasadiModel, pairs: Sequence[tuple], path: str | Path) -> Path:
    """E_p and E_k over time, superimposed for several solutions (paper Fig. energy)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    for (label, sol), c in zip(pairs, plt.rcParams["axes.prop_cycle"].by_key()["color"] * 3):
        cols = trajectory_table(model, sol, 1000.0)
        ax = axes[0] if sol.sequence != ("SEA",) else axes[1]
        ax.plot(cols["t"], cols["E_pot"], "-", color=c, label=f"{label} $E_p$")
        ax.plot(cols["t"], cols["E_kin"], "--", color=c, label=f"{label} $E_k$")
    axes[0].set_title("BSA (BRK→SEA)", fontsize=9)
    axes[1].set_title("SEA", fontsize=9)
    for ax in axes:
        ax.set_ylabel("energy [J]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=3)
    axes[1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(str(path), dpi=120)
    plt.close(fig)
    return Path(path)


def write_reproduction(rep, out: str | Path, model: CasadiModel | None = None) -> list:
    """exp1_stat.png, exp2_stat.png, energy.png and reproduce.json into `out`."""
    from testbed.experiments import DEFAULT_CONFIG, PAPER, load_model

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [
        plot_sweep(rep.tf, out / "exp1_stat.png", r"$t_f$ [s]",
                   paper=[(1.0, PAPER["tf=1 BSA [rad/s]"], "paper BSA"), (1.0, PAPER["tf=1 SEA [rad/s]"], "paper SEA")],
                   title=f"max $\\dot q$ for fixed $t_f$ ({rep.params})"),
        plot_sweep(rep.q0, out / "exp2_stat.png", r"$q_0$ [deg]", xscale=180 / math.pi,
                   paper=[(30.0, PAPER["q0=30deg BSA [rad/s]"], "paper BSA"), (30.0, PAPER["q0=30deg SEA [rad/s]"], "paper SEA")],
                   title=f"max $\\dot q$ from $q_0$, free $t_f \\leq 0.5$ s ({rep.params})"),
    ]
    try:
        model = model if model is not None else load_model(DEFAULT_CONFIG, rep.params)
        pairs = []
        for r in rep.tf:
            for tf in (0.3, 0.7, 1.0):
                if any(abs(v - tf) < 1e-9 for v in r.values):
                    i = [abs(v - tf) < 1e-9 for v in r.values].index(True)
                    pairs.append((f"t_f={tf:g}", r.solutions[i]))
        files.append(plot_energy(model, pairs, out / "energy.png"))
    except Exception:  # noqa: BLE001 - the energy figure is optional
        pass
    (out / "reproduce.json").write_text(json.dumps(rep.to_dict(), indent=2, default=float) + "\n")
    files.append(out / "reproduce.json")
    return files
