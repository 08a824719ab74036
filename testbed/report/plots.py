"""Figures in the paper's style (matplotlib, Agg backend): one solution, a sweep, energies."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from testbed.model import CasadiModel, MotorSource
from testbed.optimal.ocp import Solution
from testbed.report.writers import _output, check_arguments, trajectory_table
from testbed.naming import sequence_label

#: background colours per mode (paper Fig. exp2: yellow STG, turquoise SEA)
MODE_COLOURS = {"STG": "#fff2a8", "SEA": "#b8ece6", "BRK": "#f6c9c9", "DEC": "#dddddd"}
_EXTRA = ["#d8d0f0", "#cfe8c4", "#f3dcc0"]


def _mode_colour(mode: str, i: int) -> str:
    return MODE_COLOURS.get(mode, _EXTRA[i % len(_EXTRA)])



#: one column of a two-column paper (IEEE): figures are drawn at the size they print
COLUMN_WIDTH = 3.5  # in
FONT_SIZE = 7.5  # pt
#: a phase shorter than one 1 kHz sample is not a phase anyone can see or command
MIN_PHASE = 1e-3  # s
SWITCH_COLOURS = ["#b2182b", "#2166ac", "#1b7837", "#762a83"]
#: the file types a figure is written as (matplotlib's, less its raw buffers .raw and .rgba),
#: and an animation's; the command line's ``--plot`` and ``--gif`` take the same
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".jpg", ".jpeg", ".tif", ".tiff", ".webp", ".pgf")
GIF_SUFFIXES = (".gif",)


def figure_output(path: str | Path, suffixes: Sequence[str] = FIGURE_SUFFIXES) -> Path:
    """The file a figure is written to, its missing folders made; `OutputError` for a folder, a
    file on the way or a type matplotlib does not write (for a folder ``out``, or a name
    without a suffix, matplotlib had written ``out.png`` instead; for ``f.txt``, a ValueError).

    >>> figure_output("launch.txt")
    Traceback (most recent call last):
    ...
    testbed.errors.OutputError: 'launch.txt' is not a file type a figure is written as; give a name ending in .png, .pdf, .svg (or .svgz, .eps, .ps, .jpg, .jpeg, .tif, .tiff, .webp, .pgf)
    """
    return _output(path, suffixes, "an animation" if tuple(suffixes) == GIF_SUFFIXES else "a figure")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": FONT_SIZE, "axes.titlesize": FONT_SIZE, "axes.labelsize": FONT_SIZE,
                         "legend.fontsize": FONT_SIZE - 1, "xtick.labelsize": FONT_SIZE - 0.5,
                         "ytick.labelsize": FONT_SIZE - 0.5, "lines.linewidth": 1.2, "savefig.dpi": 300})
    return plt


def warm_up() -> None:
    """Import matplotlib and draw one small figure with mathtext (fonts, parser): what the
    first figure of a process otherwise pays (about 1 s).  `testbed.studies.paper.reproduce`
    calls it while its sweeps run, so the processes that draw its figures inherit it."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(1, 1))
    ax.set_xlabel(r"$t_f$ [s]")
    ax.plot([0, 1], [0, 1])
    fig.canvas.draw()
    plt.close(fig)


def visible_sequence(sol: Solution) -> tuple[str, ...]:
    """The modes of the phases that last at least `MIN_PHASE` (a collapsed phase is not shown)."""
    return tuple(m for m, T in zip(sol.sequence, sol.durations) if T >= MIN_PHASE) or tuple(sol.sequence[-1:])


def _shade(ax, sol: Solution):
    t0 = 0.0
    for i, (mode, T) in enumerate(zip(sol.sequence, sol.durations)):
        if T >= MIN_PHASE:
            ax.axvspan(t0, t0 + T, color=_mode_colour(mode, i), alpha=0.7, lw=0, label=f"{mode} phase")
        t0 += T


def _switch_marks(ax, sol: Solution, edges: dict, label: bool = False):
    """Optimal switching times (solid grey) and each switch's command edges (dotted, its colour)."""
    times = [t for t in np.cumsum(sol.durations)[:-1] if 0 < t < sol.tf]
    for j, t in enumerate(times):
        ax.axvline(t, color="0.35", lw=0.8, label="switch time" if label and j == 0 else None)
    for k, (name, ts) in enumerate(edges.items()):
        for j, t in enumerate(ts):
            ax.axvline(t, color=SWITCH_COLOURS[k % len(SWITCH_COLOURS)], lw=0.9, ls=":",
                       label=f"cmd {name} edge" if label and j == 0 else None)


def command_edges(model: CasadiModel, cols: dict) -> dict:
    """Times at which each switch's command (``cmd_<switch>``, delay-shifted) changes."""
    t = np.asarray(cols["t"])
    out = {}
    for sw in model.switches:
        c = np.asarray(cols[f"cmd_{sw.name}"])
        out[sw.name] = [float(t[i]) for i in np.nonzero(np.diff(c))[0] + 1]
    return out


#: the deflection of each spring: colour and line style (in print, the style tells them apart)
SPRING_STYLES = [("k", "-"), ("#d95f02", "--"), ("#7570b3", "-."), ("#1b9e77", ":")]
#: characters of a title line that fit one column at the title's font size
TITLE_CHARS = 52


def solution_title(sol: Solution) -> str:
    r"""``<file> <sequence label>: q̇(t_f) = ...``, on two lines when one would not fit a column.

    >>> from types import SimpleNamespace
    >>> print(solution_title(SimpleNamespace(model_name="configs/bsa.tb", label="BRK→SEA", final_velocity=2.0)))
    bsa.tb BRK→SEA: $\dot q(t_f)$ = +2.000 rad/s
    """
    head = f"{Path(sol.model_name).name} {sol.label}"
    value = rf"$\dot q(t_f)$ = {sol.final_velocity:+.3f} rad/s"
    # `$\dot q(t_f)$` prints as about 6 characters
    if len(head) + len(value) - 8 > TITLE_CHARS:
        return f"{head}\n{value}"
    return f"{head}: {value}"


def plot_solution(model: CasadiModel, sol: Solution, path: str | Path) -> Path:
    """Paper-style figure, one column wide: θ and q; φ; θ̇ and q̇; energies.

    The mode is the background colour (collapsed phases are not drawn), the
    optimal switching times are solid grey lines and each switch's command
    edges (moved earlier by its delay, as in the CSV) dotted lines in its colour.
    """
    check_arguments("plot_solution(model, sol, path)", ("model", model, CasadiModel), ("sol", sol, Solution))
    path = figure_output(path)
    plt = _plt()
    cols = trajectory_table(model, sol, 1000.0)
    edges = command_edges(model, cols)
    t = cols["t"]
    # constrained layout: room for the aligned y-labels, the wrapped title and the legend of
    # marks above the axes (tight_layout with a fixed top margin had clipped the labels of wide
    # tick labels, cut a long title at both ends and let a second legend row touch the axes)
    fig, axes = plt.subplots(4, 1, figsize=(COLUMN_WIDTH, 5.6), sharex=True, layout="constrained")
    fig.get_layout_engine().set(w_pad=0.02, h_pad=0.02, hspace=0.0)
    th = model.state_names[0]
    q = model.state_names[model.link_angle_index]
    qd = model.state_names[model.link_velocity_index]
    for ax in axes:
        _shade(ax, sol)
    axes[0].plot(t, cols[th], "r", label=r"$\theta$")
    axes[0].plot(t, cols[q], "b", label=r"$q$")
    axes[0].set_ylabel("angle [rad]")
    for k, s in enumerate(model.springs):  # one style per spring: the legend tells them apart
        colour, ls = SPRING_STYLES[k % len(SPRING_STYLES)]
        axes[1].plot(t, cols[f"phi_{s.name}"], color=colour, ls=ls, label=rf"$\phi_{{{s.name}}}$")
    axes[1].set_ylabel(r"deflection $\phi$ [rad]")
    u = cols[model.control_names[0]] if model.motor_source == MotorSource.VELOCITY else cols.get(f"{th}_dot", t * 0)
    axes[2].step(t, u, "r", where="post", label=r"$\dot\theta$")
    axes[2].plot(t, cols[qd], "b", label=r"$\dot q$")
    axes[2].set_ylabel("velocity [rad/s]")
    axes[3].plot(t, cols["E_kin"], "b", label=r"$E_k$ kinetic")
    axes[3].plot(t, cols["E_pot"], "g", label=r"$E_p$ spring + gravity")
    axes[3].set_ylabel("energy [J]")
    axes[3].set_xlabel("t [s]")
    marks = {}
    for i, ax in enumerate(axes):
        _switch_marks(ax, sol, edges, label=(i == 0))
        ax.set_xlim(0, max(sol.tf, 1e-3))
        ax.grid(alpha=0.3)
        h, lab = ax.get_legend_handles_labels()
        curves = {}
        for k, v in zip(lab, h):
            (marks if k.endswith(" phase") or k.startswith(("cmd ", "switch")) else curves)[k] = v
        ax.add_artist(ax.legend(curves.values(), curves.keys(), loc="best", handlelength=1.5, borderaxespad=0.3,
                                framealpha=0.8))
    fig.suptitle(solution_title(sol), fontsize=FONT_SIZE + 0.5)
    if marks:
        # above the top axes, as that axes' legend: the layout makes room for it below the title
        # (a figure legend "outside" is not stacked with the title: they overlapped)
        axes[0].legend(marks.values(), marks.keys(), loc="lower center", bbox_to_anchor=(0.5, 1.0),
                       ncol=min(len(marks), 3), frameon=False, handlelength=1.5, columnspacing=1.0,
                       borderaxespad=0.2)
    fig.align_ylabels(axes)
    fig.savefig(str(path))
    plt.close(fig)
    return Path(path)


def plot_sweep(results: Sequence, path: str | Path, xlabel: str, xscale: float = 1.0,
               paper: Sequence[tuple] = (), title: str = "", ylabel: str = r"$\dot q(t_f)$ [rad/s]",
               yscale: float = 1.0, labels: Sequence[str] | None = None, note: str = "") -> Path:
    """Final velocity over a sweep for several `SweepResult`s (exp1_stat / exp2_stat), one column wide.

    `paper` points ``(x, y, label)`` are stars (filled, then hollow) in the legend;
    `yscale` (e.g. -1 for the speed in the falling direction) multiplies the
    objectives' final velocities; `note` is a line under the axes.
    """
    path = figure_output(path)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(COLUMN_WIDTH, 3.2 if note else 2.9))
    for k, (r, style) in enumerate(zip(results, ("o-", "s--", "^-.", "d:"))):
        label = labels[k] if labels else sequence_label(r.sequence)
        y = [yscale * s.final_velocity for s in r.solutions] if yscale != 1.0 else r.objectives
        ax.plot(np.array(r.values) * xscale, y, style, ms=3.5, label=label)
    for k, (x, y, lab) in enumerate(paper):  # in the legend: a label beside a star gets clipped or covers a line
        ax.plot([x], [y], "*", ms=8, zorder=5, color="k", mfc="k" if k == 0 else "white", mew=0.9,
                label=f"{lab} (hardware)", ls="none")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    # the legend under the axes: inside, it covers points (the paper's stars sit on the lines)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False, handlelength=2.2,
              columnspacing=1.0, borderaxespad=0.0)
    if note:
        fig.text(0.01, 0.005, note, fontsize=FONT_SIZE - 1.5, ha="left", va="bottom", wrap=True)
    fig.tight_layout(pad=0.3, rect=(0, 0.07 if note else 0, 1, 1))
    fig.savefig(str(path), bbox_inches="tight", pad_inches=0.03)
    plt.close(fig)
    return Path(path)


def _tex_label(label: str) -> str:
    """``t_f=0.3`` -> ``$t_f$ = 0.3 s`` (the labels `write_reproduction` passes)."""
    if label.startswith("t_f="):
        return rf"$t_f$ = {label[4:]} s"
    return label


def plot_energy(model: CasadiModel, pairs: Sequence[tuple], path: str | Path) -> Path:
    """E_p (spring + gravity) and E_k over time for several solutions (paper Fig. energy).

    One colour per label (t_f) in both panels, the BSA's sequence on top and
    SEA-only below, each solution's switching times as a tick of its colour.
    """
    check_arguments("plot_energy(model, pairs, path)", ("model", model, CasadiModel))
    path = figure_output(path)
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(COLUMN_WIDTH, 4.3), sharex=True)
    labels = list(dict.fromkeys(label for label, _ in pairs))
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colour = {label: palette[i % len(palette)] for i, label in enumerate(labels)}
    top = next((sol.sequence for _, sol in pairs if sol.sequence != ("SEA",)), None)
    for label, sol in pairs:
        cols = trajectory_table(model, sol, 1000.0)
        ax = axes[0] if sol.sequence != ("SEA",) else axes[1]
        c = colour[label]
        ax.plot(cols["t"], cols["E_pot"], "-", color=c)
        ax.plot(cols["t"], cols["E_kin"], "--", color=c)
        t0 = 0.0
        for T in sol.durations[:-1]:
            t0 += T
            if MIN_PHASE <= t0 <= sol.tf - MIN_PHASE:
                ax.axvline(t0, color=c, lw=0.8, ls=":")
    axes[0].set_title(f"BSA ({sequence_label(top)})" if top else "BSA")
    axes[1].set_title("SEA only (the BSA in SEA mode)")
    from matplotlib.lines import Line2D

    style = [Line2D([], [], color="k", ls="-", label=r"$E_p$ spring + gravity"),
             Line2D([], [], color="k", ls="--", label=r"$E_k$ kinetic"),
             Line2D([], [], color="k", ls=":", lw=0.8, label="switch time")]
    runs = [Line2D([], [], color=colour[label], lw=2, label=_tex_label(label)) for label in labels]
    for ax in axes:
        ax.set_ylabel("energy [J]")
        ax.grid(alpha=0.3)
    # one legend for both panels, above them: inside, it covers the curves
    # matplotlib fills columns first: interleave so that the runs are the first row, the styles the second
    handles = [h for pair in zip(runs, style) for h in pair] if len(runs) == len(style) else runs + style
    fig.legend(handles=handles, loc="upper center", ncol=3, frameon=False, bbox_to_anchor=(0.5, 1.0),
               handlelength=2.0, columnspacing=1.0)
    axes[1].set_xlabel("t [s]")
    fig.tight_layout(pad=0.3, h_pad=0.5, rect=(0, 0, 1, 0.9))
    fig.savefig(str(path))
    plt.close(fig)
    return Path(path)
