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
