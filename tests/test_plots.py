"""Figures at the size a paper prints them, saying what they show."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from conftest import CONFIGS


@pytest.fixture(scope="module")
def launch():
    from testbed import compile_file
    from testbed.optimal.launch import make_spec, solve_launch

    model = compile_file(CONFIGS / "bsa.tb", params="calibrated")
    return model, solve_launch(model, make_spec(("BRK", "SEA"), tf=0.3), n_starts=2)


def test_a_collapsed_phase_is_not_in_the_title():
    from testbed.report.plots import visible_sequence

    sol = SimpleNamespace(sequence=("STG", "BRK", "SEA"), durations=[1.4e-6, 0.369, 0.105])
    assert visible_sequence(sol) == ("BRK", "SEA")
    assert visible_sequence(SimpleNamespace(sequence=("BRK", "SEA"), durations=[0.0, 1.0])) == ("SEA",)


def test_command_edges_lead_the_switch_by_the_delay(launch):
    from testbed.report.plots import command_edges
    from testbed.report.writers import trajectory_table

    model, sol = launch
    if sol.durations[0] < 0.03:
        pytest.skip("BRK collapsed at this t_f: no brake release to mark")
    edges = command_edges(model, trajectory_table(model, sol))
    assert edges["C"] == []  # the clutch stays engaged (BRK = B + C, SEA = C)
    assert edges["B"] == [pytest.approx(sol.switch_times[0] - 0.022, abs=1.5e-3)]


def _size_in(path):
    from PIL import Image

    with Image.open(path) as im:
        dpi = im.info.get("dpi", (300, 300))[0]
        return im.size[0] / dpi, im.size[1] / dpi


def test_figures_are_one_column_wide(launch, tmp_path):
    pytest.importorskip("PIL")
    from testbed.report.plots import COLUMN_WIDTH, plot_energy, plot_solution, plot_sweep
    from testbed.studies.sweep import SweepResult

    model, sol = launch
    w, h = _size_in(plot_solution(model, sol, tmp_path / "s.png"))
    assert w == pytest.approx(COLUMN_WIDTH, abs=0.05) and h < 7
    sweep = SweepResult("tf", sol.sequence, [0.3], [sol], 0.0)
    w, _ = _size_in(plot_sweep([sweep], tmp_path / "w.png", "t_f [s]", paper=[(0.3, 1.0, "paper")],
                               note="a caption line"))
    assert COLUMN_WIDTH - 0.4 < w <= COLUMN_WIDTH + 0.05  # cropped tight, never wider than the column
    w, _ = _size_in(plot_energy(model, [("t_f=0.3", sol)], tmp_path / "e.png"))
    assert w == pytest.approx(COLUMN_WIDTH, abs=0.05)


def test_nothing_is_drawn_outside_the_figure(launch, tmp_path):
    """Every text's box lies inside the canvas (no clipped labels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.report import plots

    model, sol = launch
    seen = []
    original = plt.Figure.savefig

    def check(fig, *a, **kw):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        W, H = fig.bbox.width, fig.bbox.height
        texts = list(fig.texts) + [t for lg in fig.legends for t in lg.get_texts()]
        if fig._suptitle is not None:
            texts.append(fig._suptitle)
        for ax in fig.axes:
            texts += [ax.title, ax.xaxis.label, ax.yaxis.label]
            if ax.get_legend():
                texts += list(ax.get_legend().get_texts())
        for text in texts:  # tick labels outside the view are never drawn, so they are not checked
            if not text.get_visible() or not text.get_text().strip():
                continue
            box = text.get_window_extent(renderer)
            if kw.get("bbox_inches") != "tight":
                assert box.x0 >= -1 and box.y0 >= -1 and box.x1 <= W + 1 and box.y1 <= H + 1, text.get_text()
        seen.append(fig)
        return original(fig, *a, **kw)

    plt.Figure.savefig = check
    try:
        plots.plot_solution(model, sol, tmp_path / "s.png")
        plots.plot_energy(model, [("t_f=0.3", sol)], tmp_path / "e.png")
    finally:
        plt.Figure.savefig = original
    assert len(seen) == 2
    assert np.isfinite(sol.final_velocity)
