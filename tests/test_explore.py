"""`testbed explore`: same table on a process pool and on a Dask LocalCluster; resume."""

import csv

import pytest

from testbed.studies.explore import load_study, run_study, plot_study
from testbed.cli import main

from conftest import CONFIGS

STUDY = f"""
name: tiny
params: calibrated
configs:
  SEA: {CONFIGS / 'sea.tb'}
parameters:
  S.K: [10, 20]
experiments:
  - tf: [0.3]
sequences:
  SEA: [[SEA]]
"""


@pytest.fixture
def study_file(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(STUDY)
    return path


def _rows(path):
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


@pytest.mark.slow
@pytest.mark.ci
def test_pool_and_local_cluster_give_the_same_table(study_file, tmp_path):
    distributed = pytest.importorskip("distributed")
    pool = load_study(study_file, output=tmp_path / "pool.csv")
    run_study(pool, workers=2, progress=False)
    dask_study = load_study(study_file, output=tmp_path / "dask.csv")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            run_study(dask_study, client=client, progress=False)
    a, b = _rows(tmp_path / "pool.csv"), _rows(tmp_path / "dask.csv")
    assert len(a) == 2 and a == b
    assert all(r["status"] == "Solve_Succeeded" and float(r["objective"]) > 0 for r in a)
    # the stiffer spring reaches a different speed: the sweep really changed p
    assert a[0]["parameters"] != a[1]["parameters"] and a[0]["objective"] != a[1]["objective"]
    assert plot_study(a, pool.swept, tmp_path / "p.png").stat().st_size > 1000


@pytest.mark.slow
@pytest.mark.ci
def test_resume_after_stop_does_not_recompute(study_file, tmp_path):
    out = tmp_path / "r.csv"
    study = load_study(study_file, output=out)
    solved = []
    run_study(study, workers=1, progress=False, limit=1, on_row=solved.append)  # "stopped" after one point
    assert len(solved) == 1 and len(_rows(out)) == 1
    run_study(study, workers=1, progress=False, on_row=solved.append)
    assert len(solved) == 2  # only the missing point was solved
    rows = _rows(out)
    assert [r["key"] for r in rows] == [p.key for p in study.points]


def test_study_errors_are_clear(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(STUDY.replace("S.K:", "S.Kx:"))
    assert main(["explore", str(bad)]) == 2
    assert "has no parameter 'S.Kx'" in capsys.readouterr().err
    bad.write_text(STUDY.replace("[[SEA]]", "[[SAE]]"))
    assert main(["explore", str(bad)]) == 2
    assert "did you mean 'SEA'" in capsys.readouterr().err


def test_study_knows_units_files_and_its_users_library(study_file, tmp_path):
    """The plot's axis unit and config labels come from the study; --library changes the keys."""
    plain = load_study(study_file)
    assert plain.units == {"S.K": "N*m/rad"} and plain.config_files == {"SEA": "sea.tb"}
    lib = tmp_path / "lib.yaml"
    lib.write_text("modules:\n  Flywheel: {letter: W, ports: [a^f, a^m], parameters: {J: {value: 1.0e-3, "
                   "unit: kg*m^2}}, shafts: {h: {ports: [a^f, a^m], parts: [J]}}}\n")
    layered = load_study(study_file, libraries=[lib])
    assert [p.key for p in layered.points] != [p.key for p in plain.points]  # a rerun re-solves
    lib.write_text(lib.read_text().replace("1.0e-3", "2.0e-3"))
    edited = load_study(study_file, libraries=[lib])
    assert [p.key for p in edited.points] != [p.key for p in layered.points]
    assert load_study(study_file).points[0].key == plain.points[0].key  # without a library: keys as before


def test_study_plot_is_labelled(tmp_path):
    import json

    rows = [{"config": c, "experiment": "tf", "tf": "0.5", "q0_deg": "0.0", "parameters": json.dumps({"S.K": k}),
             "objective": str(5 + k / 10 + (c == "BSA")), "sequence": "SEA"} for c in ("BSA", "SEA") for k in (10, 20)]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    captured = {}
    original = plt.Figure.savefig

    def grab(fig, *a, **kw):
        ax = fig.axes[0]
        captured.update(x=ax.get_xlabel(), title=ax.get_title(),
                        labels=[t.get_text() for t in ax.get_legend().get_texts()],
                        markers={line.get_marker() for line in ax.get_lines()})
        return original(fig, *a, **kw)

    plt.Figure.savefig = grab
    try:
        plot_study(rows, ("S.K",), tmp_path / "p.png", units={"S.K": "N*m/rad"},
                   config_files={"BSA": "bsa.tb", "SEA": "sea.tb"}, title="study s")
    finally:
        plt.Figure.savefig = original
    assert captured["x"] == "S.K [N*m/rad]" and captured["title"] == "study s"
    assert captured["labels"] == ["BSA (bsa.tb), $t_f$ = 0.5 s", "SEA (sea.tb), $t_f$ = 0.5 s"]
    assert len(captured["markers"]) == 2  # configurations differ by marker, not only by colour


@pytest.mark.parametrize("body, message", [
    ("sequences: {A: [[BRK, SAE]]}\n", "sequences.A: no mode named 'SAE' (did you mean 'SEA'?)"),
    ('parameters: {S.K: "5:1:1"}\n', "parameters.S.K: range '5:1:1' needs START <= STOP and STEP > 0"),
    ("experiments: [{tf: [0.5, true]}]\n", "experiments.tf: give a list of numbers"),
])
def test_a_bad_study_names_its_file_and_key(tmp_path, body, message):
    """A mistyped mode said neither the file nor where in it; a range said 'study:'."""
    from testbed.errors import TestbedError

    study = tmp_path / "s.yaml"
    study.write_text(f"name: s\nconfigs: {{A: {CONFIGS / 'bsa.tb'}}}\n" + body)
    with pytest.raises(TestbedError) as err:
        load_study(study)
    assert str(err.value).startswith(f"{study}: {message}")


def test_a_grid_value_the_library_does_not_admit_is_refused_before_any_solve(tmp_path):
    """S.K from 0 had been solved as a spring without stiffness (0 rad/s rows)."""
    from testbed.errors import InvalidValueError

    study = tmp_path / "s.yaml"
    study.write_text(f"name: s\nconfigs: {{A: {CONFIGS / 'bsa.tb'}}}\nparameters: {{S.K: '0:10:5'}}\n")
    with pytest.raises(InvalidValueError, match=r"parameters.S.K: S.K = 0 N\*m/rad: must be > 0 N\*m/rad"):
        load_study(study)


@pytest.mark.parametrize("body, message", [
    ("experiments: [{q0_deg: [30], tf_max: abc}]\n", "experiments.tf_max: cannot read 'abc'"),
    ("experiments: [{q0_deg: [30], tf_max: [0.3, 0.4]}]\n", "experiments.tf_max: give one positive number"),
    ("experiments: [{tf: [0.3], q0_deg: [30]}]\n", "experiments: an experiment has tf (fixed final times"),
    ("experiments: [{tf: [0.3], tf_max: 0.5}]\n", "not both; tf_max is in one with tf"),
    ("experiments: [{tf: [0.3], tf_mx: 1}]\n", "experiments: unknown key 'tf_mx' (did you mean 'tf_max'?)"),
    ("experiments: [{q0_deg: [.nan]}]\n", "experiments.q0_deg: nan is not a finite number"),
    ("max_phases: two\n", "max_phases: give a whole number of at least 1"),
    ("max_phases: 0\n", "max_phases: give a whole number of at least 1"),
    ('sequences: "SEA"\n', "sequences: give a list of sequences"),
    ("sequences: {B: [[SEA]]}\n", "sequences: 'B' is not one of the configs (A)"),
    ("sequences: {A: [[SEA, 3]]}\n", "sequences.A: ['SEA', 3] is not a sequence of modes"),
])
def test_a_study_entry_that_was_ignored_or_a_bug_is_refused(tmp_path, body, message):
    """These had been internal errors (tf_max: abc, max_phases: two), silently ignored (q0_deg beside
    tf, a mistyped experiment key or config name), solved as an error row (q0_deg NaN) or a message
    about a flag nobody gave (max_phases: 0 said --max-phases)."""
    from testbed.errors import TestbedError

    study = tmp_path / "s.yaml"
    study.write_text(f"name: s\nconfigs: {{A: {CONFIGS / 'sea.tb'}}}\n" + body)
    with pytest.raises(TestbedError) as err:
        load_study(study)
    assert str(err.value).startswith(f"{study}: ") and message in str(err.value)


def test_a_sequence_may_be_written_as_on_the_command_line(tmp_path):
    """`sequences: {A: [SEA]}` had been read letter by letter ('no mode named S')."""
    study = tmp_path / "s.yaml"
    study.write_text(f"name: s\nconfigs: {{A: {CONFIGS / 'bsa.tb'}}}\nsequences: {{A: [SEA, 'BRK,SEA', [STG, SEA]]}}\n")
    assert [p.sequence for p in load_study(study).points] == [("SEA",), ("BRK", "SEA"), ("STG", "SEA")]


@pytest.mark.parametrize("name, message", [
    ("res.png", "the result table is a CSV file; give a name ending in .csv"),
    ("s.yaml", "is the command's input (STUDY); give the output another name"),
    ("user.csv", "exists and is not a result table of a study"),
])
def test_the_table_never_overwrites_another_file(tmp_path, name, message, capsys):
    """`explore s.yaml -o res.png` wrote the table and then the plot into res.png (exit 0; the
    rerun was an internal error), `-o s.yaml` replaced the study with its table, and any CSV
    the user had was overwritten."""
    study = tmp_path / "s.yaml"
    study.write_text(f"name: s\nconfigs: {{A: {CONFIGS / 'sea.tb'}}}\n")
    (tmp_path / "user.csv").write_text("a,b\n1,2\n")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert main(["explore", str(study), "-o", str(tmp_path / name), "--quiet"]) == 2
    assert message in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
