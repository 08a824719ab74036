"""Figures in the paper's style (matplotlib, Agg backend): one solution, a sweep, energies."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from testbed.model import CasadiModel
from testbed.optimal.ocp import Solution
from testbed.report.writers import trajectory_table
from testbed.naming import sequence_label

#: background colours per mode (paper Fig. exp2: yellow STG, turquoise SEA)
MODE_COLOURS = {"STG": "#fff2a8", "SEA": "#b8ece6", "BRK": "#f6c9c9", "DEC": "#dddddd"}
_EXTRA = ["#d8d0f0", "#cfe8c4", "#f3dcc0"]


def _mode_colour(mode: str, i: int) -> str:
    return MODE_COLOURS.get(mode, _EXTRA[i % len(_EXTRA)])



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
    fig.suptitle(f"{sol.model_name} {sequence_label(sol.sequence)}: v(t_f) = {sol.final_velocity:.3f} rad/s")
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
        ax.plot(np.array(r.values) * xscale, r.objectives, style, label=sequence_label(r.sequence))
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
