"""Figures of an arm's throw: the stroboscopic plot (poses every 20 ms and the tip path,
joint angles and speeds, tip speed, each joint's mode as a band), an optional GIF,
and the t_f sweep."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from testbed.model import CasadiModel
from testbed.optimal.throw import ThrowResult
from testbed.report.plots import GIF_SUFFIXES, MODE_COLOURS, _plt, figure_output
from testbed.report.writers import check_arguments

_EXTRA = ["#d8d0f0", "#cfe8c4", "#f3dcc0", "#c0d8f3"]


def sample_throw(model: CasadiModel, result: ThrowResult, dt: float = 1e-3) -> dict:
    """Time series of a throw: t, x, joint points, tip speed, and each joint's mode per sample.

    >>> series = sample_throw(model, result)        # doctest: +SKIP
    >>> series["points"].shape                       # doctest: +SKIP
    (1001, 3, 2)
    """
    sol = result.best
    tf = max(sol.tf, dt)
    t = np.linspace(0.0, tf, int(round(tf / dt)) + 1)
    X, U, P = sol.sample(t)
    p = sol.params
    pts = np.array([np.array(model.functions["arm_points"](x, p)).ravel() for x in X]).reshape(len(t), -1, 2)
    tip_v = np.array([np.array(model.functions["tip_velocity"](x, p)).ravel() for x in X])
    joints = model.options["arm"]["joints"]
    sep = model.options["arm"].get("mode_separator", "|")
    modes = [sol.sequence[int(k)].split(sep) for k in P]
    return {"t": t, "x": X, "u": U, "points": pts, "tip_velocity": tip_v,
            "tip_speed": np.linalg.norm(tip_v, axis=1), "joint_modes": modes,
            "joints": [j["name"] for j in joints]}


def _bands(ax, t, modes: list, row: int, colour_of) -> None:
    start = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or modes[k][row] != modes[start][row]:
            ax.axvspan(t[start], t[min(k, len(t) - 1)], color=colour_of(modes[start][row]), alpha=0.6, lw=0)
            start = k


def objective_unit(objective) -> str:
    """The unit of a throw's objective: a joint's speed in rad/s, the tip's in m/s."""
    return "rad/s" if objective.kind == "joint_speed" else "m/s"


def plot_strobe(model: CasadiModel, result: ThrowResult, path: str | Path, every: float = 0.02) -> Path:
    """The stroboscopic figure of one throw (poses every `every` seconds)."""
    check_arguments("plot_strobe(model, result, path)", ("model", model, CasadiModel), ("result", result, ThrowResult))
    path = figure_output(path)
    plt = _plt()
    s = sample_throw(model, result)
    t, pts = s["t"], s["points"]
    names = s["joints"]
    seen: dict[str, str] = {}

    def colour_of(mode: str) -> str:
        if mode not in seen:
            seen[mode] = MODE_COLOURS.get(mode, _EXTRA[len(seen) % len(_EXTRA)])
        return seen[mode]

    fig = plt.figure(figsize=(14, 4.6))
    grid = fig.add_gridspec(len(names) + 3, 4, width_ratios=[1.25, 1, 1, 1])
    ax_arm = fig.add_subplot(grid[:, 0])
    step = max(int(round(every / (t[1] - t[0]))), 1) if len(t) > 1 else 1
    cmap = plt.get_cmap("viridis")
    for k in range(0, len(t), step):
        ax_arm.plot(pts[k, :, 0], pts[k, :, 1], "-o", color=cmap(k / max(len(t) - 1, 1)), lw=1.2, ms=2.5, alpha=0.8)
    ax_arm.plot(pts[:, -1, 0], pts[:, -1, 1], "r-", lw=1.0, label="tip path")
    ax_arm.plot(pts[-1, :, 0], pts[-1, :, 1], "k-o", lw=2.0, ms=3, label=rf"$t_f$ = {t[-1]:.2f} s")
    v_end = s["tip_velocity"][-1]
    scale = 0.05
    ax_arm.arrow(pts[-1, -1, 0], pts[-1, -1, 1], scale * v_end[0], scale * v_end[1], width=0.004, color="r")
    ax_arm.set_aspect("equal")
    ax_arm.set_title(f"poses every {every * 1e3:.0f} ms", fontsize=9)
    ax_arm.set_xlabel("x [m]")
    ax_arm.set_ylabel("y [m]")
    ax_arm.legend(fontsize=7, loc="best")
    ax_arm.grid(alpha=0.3)
    rows = len(names) + 3
    ax_modes = [fig.add_subplot(grid[j, 1:]) for j in range(len(names))]
    ax_q = fig.add_subplot(grid[len(names):rows, 1])
    ax_v = fig.add_subplot(grid[len(names):rows, 2])
    ax_tip = fig.add_subplot(grid[len(names):rows, 3])
    for j, (ax, name) in enumerate(zip(ax_modes, names)):
        _bands(ax, t, s["joint_modes"], j, colour_of)
        ax.set_yticks([])
        ax.set_xlim(t[0], t[-1])
        ax.set_xticks([])
        ax.set_ylabel(name, rotation=0, ha="right", va="center", fontsize=8)
    joints = model.options["arm"]["joints"]
    for j, jd in enumerate(joints):
        qi = model.state_names.index(jd["link"])
        vi = model.state_names.index(jd["link"] + "_dot")
        ax_q.plot(t, s["x"][:, qi], label=f"$q$ {jd['name']}")
        ax_v.plot(t, s["x"][:, vi], label=rf"$\dot q$ {jd['name']}")
    ax_tip.plot(t, s["tip_speed"], "r")
    ax_q.set_ylabel("angle [rad]")
    ax_v.set_ylabel("joint speed [rad/s]")
    ax_tip.set_ylabel("tip speed [m/s]")
    for ax in (ax_q, ax_v, ax_tip):
        ax.set_xlabel("t [s]")
        ax.set_xlim(t[0], t[-1])
        ax.grid(alpha=0.3)
    ax_q.legend(fontsize=7)
    ax_v.legend(fontsize=7)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.6) for c in seen.values()]
    ax_modes[0].legend(handles, list(seen), fontsize=7, ncol=len(seen), loc="upper left", bbox_to_anchor=(0, 1.9))
    fig.suptitle(f"{Path(result.model_name).name}: {result.spec.objective.describe()} {result.objective:.3f} "
                 rf"{objective_unit(result.spec.objective)} at $t_f$; {result.release_order()}", fontsize=9)
    fig.tight_layout()
    fig.savefig(str(path), dpi=120)
    plt.close(fig)
    return Path(path)


def write_gif(model: CasadiModel, result: ThrowResult, path: str | Path, fps: int = 50, dpi: int = 120) -> Path:
    """An animated GIF of the throw, one frame every 1/fps seconds, 4 inches square at `dpi`.

    The axes, grid and ticks are drawn once and each frame draws only the arm, the tip's path
    and the label onto a copy of them (Agg), written by Pillow: matplotlib's `FuncAnimation`
    redrew the whole figure twice per frame at the figures' 300 dpi (11 s for 31 frames of a
    0.6 s throw; 0.5 s so)."""
    check_arguments("write_gif(model, result, path)", ("model", model, CasadiModel), ("result", result, ThrowResult))
    path = figure_output(path, GIF_SUFFIXES)
    plt = _plt()
    from PIL import Image

    s = sample_throw(model, result)
    t, pts = s["t"], s["points"]
    step = max(int(round(1.0 / fps / (t[1] - t[0]))), 1) if len(t) > 1 else 1
    frames = list(range(0, len(t), step))
    frames += [len(t) - 1] if frames[-1] != len(t) - 1 else []  # the last sample once
    reach = float(np.abs(pts).max()) * 1.1
    fig, ax = plt.subplots(figsize=(4, 4), dpi=dpi)
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.subplots_adjust(left=0.17, right=0.97, bottom=0.12, top=0.97)  # room for the axis labels
    (arm_line,) = ax.plot([], [], "k-o", lw=2, animated=True)
    (tip_line,) = ax.plot([], [], "r-", lw=1, animated=True)
    label = ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=8, va="top", animated=True)
    canvas = fig.canvas
    canvas.draw()  # everything but the animated artists
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in frames:
        canvas.restore_region(background)
        arm_line.set_data(pts[k, :, 0], pts[k, :, 1])
        tip_line.set_data(pts[:k + 1, -1, 0], pts[:k + 1, -1, 1])
        label.set_text(f"t = {t[k]:.3f} s  {' | '.join(s['joint_modes'][k])}")
        for artist in (tip_line, arm_line, label):
            ax.draw_artist(artist)
        images.append(Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy()))
    plt.close(fig)
    images[0].save(str(path), save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return Path(path)


def plot_throw_sweep(rows: Sequence[dict], series: Sequence[tuple[str, str]], path: str | Path,
                     title: str = "", ylabel: str = r"tip speed at $t_f$ [m/s]") -> Path:
    """Objective over t_f, one line per (column, label) of `series`; `title` says which values
    they are (`testbed.studies.throw.sweep_series`: certified or screening).

    A certified column (``<series>_certified``) whose point did not converge
    (``<series>_converged`` false) has that point drawn hollow, and the legend says so.
    """
    path = figure_output(path)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    tf = np.array([r["tf"] for r in rows], dtype=float)
    hollow = False
    for (key, label), style in zip(series, ("o-", "s--", "^-.", "d:")):
        y = np.array([_value(r.get(key)) for r in rows], dtype=float)
        (line,) = ax.plot(tf, y, style, label=label)
        base = key[: -len("_certified")] if key.endswith("_certified") else None
        bad = np.array([base is not None and r.get(f"{base}_converged") is False for r in rows], dtype=bool)
        if bad.any():
            hollow = True
            ax.plot(tf[bad], y[bad], style[0], ls="none", color=line.get_color(), mfc="white", zorder=3)
    if hollow:
        ax.plot([], [], "o", ls="none", color="0.3", mfc="white", label="hollow: not converged")
    ax.set_xlabel(r"$t_f$ [s]")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path), dpi=120)
    plt.close(fig)
    return Path(path)


def _value(v) -> float:
    return np.nan if v is None else float(v)
