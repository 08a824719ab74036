"""Measured against simulated in the paper's style: measured solid, simulated
dotted; θ and q; φ; velocities; spring torque; the modes the switches are in
as background bands; and the spring's torque over its deflection (the
hysteresis loop) where both are measured."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from testbed.identify.compare import Comparison
from testbed.model import CasadiModel
from testbed.report.plots import _mode_colour, _plt, figure_output

__all__ = ["plot_comparisons"]


def _bands(ax, t: np.ndarray, modes: list[str], label: bool) -> None:
    start = 0
    seen: set[str] = set()
    for k in range(1, len(modes) + 1):
        if k == len(modes) or modes[k] != modes[start]:
            m = modes[start]
            ax.axvspan(t[start], t[min(k, len(t) - 1)], color=_mode_colour(m, len(seen)), alpha=0.6, lw=0,
                       label=m if label and m not in seen else None)
            seen.add(m)
            start = k


def plot_comparisons(model: CasadiModel, comparisons: Sequence[Comparison], path: str | Path,
                     labels: Sequence[str] | None = None) -> Path:
    """One row of panels per run: angles (θ, q), φ, velocities, τ_s; measured solid,
    simulated dotted; mode bands from the replay's switch states.

    Examples
    --------
    >>> plot_comparisons(model, [comparison], "compare.png")  # doctest: +SKIP
    """
    path = figure_output(path)  # a folder or f.txt refused before drawing, as every figure writer does
    plt = _plt()
    groups = [("angle [rad]", lambda c: not c.endswith("_dot") and not c.startswith(("phi_", "tau_s_"))),
              (r"$\phi$ [rad]", lambda c: c.startswith("phi_")),
              ("velocity [rad/s]", lambda c: c.endswith("_dot")),
              (r"$\tau_s$ [N m]", lambda c: c.startswith("tau_s_"))]
    used = [g for g in groups if any(g[1](c) for cmp in comparisons for c in cmp.run.measured)]
    loops = [s.name for s in model.springs
             if any(f"phi_{s.name}" in c.run.measured and f"tau_s_{s.name}" in c.run.measured for c in comparisons)]
    rows = len(comparisons)
    ncols = len(used) + (1 if loops else 0)
    fig, axes = plt.subplots(rows, ncols, figsize=(3.6 * ncols, 2.8 * rows), squeeze=False)
    colours = ["r", "b", "g", "m", "c", "k"]
    for r, cmp in enumerate(comparisons):
        t = cmp.run.t - cmp.run.t[0]
        modes = cmp.replay.schedule.mode_at_samples()
        for a, (label, pick) in enumerate(used):
            ax = axes[r][a]
            _bands(ax, t, modes, label=a == 0)
            chans = [c for c in cmp.run.measured if pick(c)]
            for i, c in enumerate(chans):
                col = colours[i % len(colours)]
                ax.plot(t, cmp.run.measured[c], "-", color=col, lw=1.0, label=f"{c} measured")
                ax.plot(t, cmp.replay.channels[c], ":", color=col, lw=1.6, label=f"{c} simulated")
            ax.set_ylabel(label)
            ax.set_xlabel("t [s]")
            if r == 0:
                ax.legend(fontsize=6, loc="best")
        if loops:  # the spring characteristic (paper Fig. stiffness model): torque over deflection
            ax = axes[r][-1]
            for i, s in enumerate(loops):
                phi, tau = f"phi_{s}", f"tau_s_{s}"
                if phi in cmp.run.measured and tau in cmp.run.measured:
                    col = colours[i % len(colours)]
                    ax.plot(cmp.run.measured[phi], cmp.run.measured[tau], "-", color=col, lw=0.8, label=f"{s} measured")
                    ax.plot(cmp.replay.channels[phi], cmp.replay.channels[tau], ":", color=col, lw=1.4,
                            label=f"{s} simulated")
            ax.set_xlabel(r"$\phi$ [rad]")
            ax.set_ylabel(r"$\tau_s$ [N m]")
            if r == 0:
                ax.legend(fontsize=6, loc="best")
        title = labels[r] if labels else Path(cmp.run.path).name
        axes[r][0].set_title(title, fontsize=8, loc="left")
    fig.tight_layout()
    fig.savefig(str(path), dpi=150)
    plt.close(fig)
    return Path(path)
