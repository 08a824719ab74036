"""What a newcomer found the outputs did not say: which model, parameter set and sweep produced a
sweep's CSV, JSON and figure, which printed points did not fully converge, which file `explore`
writes (and that it writes no plot without a parameter grid), and what `examples/launch.py`
compares the BSA with."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import sys
from types import SimpleNamespace

import pytest

from testbed.cli.main import main

from conftest import CONFIGS, ROOT


@pytest.fixture
def titles(monkeypatch):
    """The axes titles of every figure saved while the test runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seen = []
    original = plt.Figure.savefig

    def grab(fig, *a, **kw):
        seen.append([ax.get_title() for ax in fig.axes])
        return original(fig, *a, **kw)

    monkeypatch.setattr(plt.Figure, "savefig", grab)
    return seen


def _comments(path) -> list[str]:
    return [line[2:].rstrip("\n") for line in path.read_text().splitlines(keepends=True) if line.startswith("#")]


# 1. the sweep's outputs say what produced them ----------------------------------------------

def test_a_sweeps_csv_json_and_plot_name_the_model_and_the_parameter_set(tmp_path, capsys, titles):
    """The CSV had only ``sequence,tf,q0_deg,...`` (no units, no model file, no parameter set: a
    paper-set and a calibrated sweep could not be told apart), the JSON only kind/unit/results,
    the figure no title."""
    import pandas as pd

    from testbed.cli.optimal import _CsvRecorder

    csv_path, png = tmp_path / "s.csv", tmp_path / "s.png"
    code = main(["sweep", str(CONFIGS / "sea.tb"), "--sequence", "SEA", "--tf", "0.2,0.3", "--params", "calibrated",
                 "--csv", str(csv_path), "--plot", str(png), "--json", "--workers", "1"])
    out, err = capsys.readouterr()
    assert code == 0, err
    notes = "\n".join(_comments(csv_path))
    assert f"model: {CONFIGS / 'sea.tb'}" in notes and "parameter set: calibrated" in notes
    assert "parameter overrides: none" in notes and "sweep over t_f" in notes
    for unit in ("tf [s]", "q0_deg [deg]", "objective [rad/s]", "final_velocity [rad/s]", "durations [s]"):
        assert unit in notes
    table = pd.read_csv(csv_path, comment="#")  # as the comment lines say
    assert list(table.columns) == _CsvRecorder.HEADER and list(table["tf"]) == [0.2, 0.3]
    assert set(table["status"]) == {"Solve_Succeeded"}
    data = json.loads(out)
    assert data["model"] == str(CONFIGS / "sea.tb") and data["parameter_set"] == "calibrated"
    assert "tf_max" not in data  # a --tf sweep fixes each t_f
    assert data["results"][0]["objectives"] == pytest.approx(list(table["objective"]))
    assert png.stat().st_size > 1000
    assert titles == [["sea.tb, calibrated parameters"]]


def _fake_sweep(monkeypatch, kind, values, statuses):
    """`sweep_with_baseline` returning BRK->SEA and SEA over `values` without solving; each
    point is reported to `progress` as a sweep does."""
    from testbed.studies import sweep
    from testbed.studies.sweep import SweepResult

    def fake(source, params, sequence, kind_, values_, tf_max=0.5, progress=None, workers=2, refine=False):
        results = []
        for seq, base in ((("BRK", "SEA"), 3.0), (("SEA",), 2.0)):
            sols = [SimpleNamespace(sequence=seq, tf=tf_max if kind == "q0" else v,
                                    status=statuses.get((seq, k), "Solve_Succeeded"),
                                    spec=SimpleNamespace(q0=v if kind == "q0" else 0.0), objective=base + 0.1 * k,
                                    final_velocity=-(base + 0.1 * k) if kind == "q0" else base + 0.1 * k,
                                    durations=[0.1] * len(seq))
                    for k, v in enumerate(values_)]
            for k, s in enumerate(sols):
                progress(k + 1, len(sols), s)
            results.append(SweepResult(kind_, seq, list(values_), sols))
        return results

    monkeypatch.setattr(sweep, "sweep_with_baseline", fake)


def test_a_q0_sweeps_outputs_give_the_bound_of_its_free_final_time(tmp_path, capsys, titles, monkeypatch):
    _fake_sweep(monkeypatch, "q0", [math.radians(10), math.radians(30)], {})
    csv_path = tmp_path / "q.csv"
    code = main(["sweep", str(CONFIGS / "bsa.tb"), "--sequence", "BRK,SEA", "--q0", "10,30deg", "--tf-max", "0.3",
                 "--params", "calibrated", "--csv", str(csv_path), "--plot", str(tmp_path / "q.png"), "--json",
                 "--no-refine"])
    out, err = capsys.readouterr()
    assert code == 0, err
    data = json.loads(out)
    assert (data["kind"], data["model"], data["parameter_set"], data["tf_max"]) == ("q0", str(CONFIGS / "bsa.tb"),
                                                                                     "calibrated", 0.3)
    assert data["refined"] is False
    notes = "\n".join(_comments(csv_path))
    assert "free final time t_f <= 0.3 s" in notes and "unrefined" in notes and "falls from q0" in notes
    rows = list(csv.DictReader(line for line in csv_path.read_text().splitlines() if not line.startswith("#")))
    assert [(r["sequence"], r["q0_deg"]) for r in rows] == [("BRK->SEA", "10"), ("BRK->SEA", "30"), ("SEA", "10"),
                                                             ("SEA", "30")]
    assert titles == [[r"bsa.tb, calibrated parameters, $t_f \leq 0.3$ s"]]


def test_the_printed_sweep_marks_a_point_that_did_not_fully_converge(capsys, monkeypatch):
    """`sweep --sequence SEA,BRK,SEA --tf 0.1:0.5:0.2` had Solved_To_Acceptable_Level at 0.5 s,
    visible only in the CSV."""
    _fake_sweep(monkeypatch, "tf", [0.1, 0.3, 0.5], {(("BRK", "SEA"), 2): "Solved_To_Acceptable_Level"})
    assert main(["sweep", str(CONFIGS / "bsa.tb"), "--sequence", "BRK,SEA", "--tf", "0.1:0.5:0.2",
                 "--params", "calibrated"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split() == ["0.1", "3.0000", "2.0000"]
    assert lines[3].split() == ["0.5", "3.2000*", "2.2000"]
    assert lines[-1] == "* not Solve_Succeeded: BRK→SEA at t_f = 0.5 s: Solved_To_Acceptable_Level"
    assert len(lines) == 5


# 2. explore: the table's name, and no plot said --------------------------------------------

def test_explore_names_its_table_after_the_yaml_file_and_says_when_it_writes_no_plot(tmp_path, capsys):
    """``q.yaml`` with ``name: qstudy`` writes ``q.csv`` (as --help says; the README had said the
    study's name); without ``parameters:`` there is no plot, and that had gone unsaid."""
    study = tmp_path / "q.yaml"
    study.write_text(f"name: qstudy\nparams: calibrated\nconfigs:\n  SEA: {CONFIGS / 'sea.tb'}\n"
                     "experiments:\n  - tf: [0.2]\nsequences:\n  SEA: [[SEA]]\n")
    code = main(["explore", str(study), "--workers", "1", "--quiet"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["q.csv", "q.yaml"]
    assert "study qstudy: 1 OCP ->" in err and str(tmp_path / "q.csv") in err
    assert "note: no plot written (q.png)" in err and "'parameters:'" in err
    assert out.startswith(f"1 rows in {tmp_path / 'q.csv'}")


def test_explores_help_names_the_default_table_as_the_code_does(capsys):
    with pytest.raises(SystemExit):
        main(["explore", "--help"])
    assert "default: the YAML's name as .csv" in " ".join(capsys.readouterr().out.split())


# 3. examples/launch.py compares with SEA-only solved the same way ---------------------------

def test_the_launch_example_compares_with_sea_only_solved_as_the_bsa(tmp_path, capsys, monkeypatch):
    """It printed ``SEA-only: 5.879 rad/s`` (``info['baseline']``: the starting grid, unrefined)
    beside a refined BRK->SEA, while `solve --sequence SEA --tf 1` gives 5.8874."""
    spec = importlib.util.spec_from_file_location("launch_example", ROOT / "examples" / "launch.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    asked = []

    def solve_launch(model, spec, **kw):
        asked.append((spec.sequence, spec.tf, spec.tf_max, kw.get("refine", True)))
        v = {("BRK", "SEA"): 5.8882, ("SEA",): 5.8874, ("STG", "SEA"): -5.401}[spec.sequence]
        return SimpleNamespace(final_velocity=v, objective=abs(v), tf=spec.tf or 0.281, switch_times=[0.339],
                               info={"baseline": {"sequence": ["SEA"], "objective": 5.879},
                                     "simulation": {"mismatch": 3e-5},
                                     "replay": {"hysteresis_loss": 0.057, "delay_loss": 0.046}})

    model = SimpleNamespace(name="bsa.tb", state_names=["theta"], mode_names=["SEA"])
    monkeypatch.setattr(example, "compile_file", lambda *a, **kw: model)
    monkeypatch.setattr(example, "make_spec", lambda seq, tf=None, tf_max=None, q0=0.0, model=None:
                        SimpleNamespace(sequence=tuple(seq), tf=tf, tf_max=tf_max))
    monkeypatch.setattr(example, "solve_launch", solve_launch)
    for name in ("write_csv", "write_mat", "write_json", "plot_solution"):
        monkeypatch.setattr(example, name, lambda *a, **kw: None)
    monkeypatch.setattr(sys, "argv", ["launch.py", "--out", str(tmp_path / "out")])
    example.main()
    out = capsys.readouterr().out
    assert (("SEA",), 1.0, None, True) in asked  # SEA-only at the BSA's t_f, refined as it is
    assert "5.8874 rad/s" in out and "5.879" not in out
