"""testbed.report.progress (rich bars on stderr) and testbed.report.incremental (row-by-row CSV)."""

import io
import math
from types import SimpleNamespace

import pytest

from testbed.report.incremental import IncrementalCsv, read_rows
from testbed.report.progress import progress_bar, shows_progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_draws_on_a_terminal():
    out = _Terminal()
    with progress_bar("sweep tf", stream=out) as update:
        for k in range(1, 4):
            update(k, 3, f"last {k}.000 rad/s")
    text = out.getvalue()
    assert "sweep tf" in text and "3/3" in text and "last 3.000 rad/s" in text


@pytest.mark.parametrize("stream, quiet", [(io.StringIO(), False), (_Terminal(), True)], ids=["pipe", "quiet"])
def test_progress_is_silent_off_a_terminal_or_when_quiet(stream, quiet):
    assert not shows_progress(stream, quiet)
    with progress_bar("search", quiet=quiet, stream=stream) as update:
        update(1, 2, "BRK→SEA")
        update(2, 2, "SEA")
    assert stream.getvalue() == ""


def test_progress_bar_closes_when_the_work_fails():
    out = _Terminal()
    with pytest.raises(RuntimeError):
        with progress_bar("explore", stream=out) as update:
            update(1, 5, "")
            raise RuntimeError("a worker died")
    assert "1/5" in out.getvalue()


def test_incremental_rows_are_on_disk_before_the_table_is_closed(tmp_path):
    path = tmp_path / "t.csv"
    table = IncrementalCsv(path, ["a", "b"])
    table.add({"a": 1, "b": "x"})
    assert read_rows(path) == [{"a": "1", "b": "x"}]  # readable while still open (an interruption keeps it)
    table.add({"a": 2})
    table.close()
    assert read_rows(path) == [{"a": "1", "b": "x"}, {"a": "2", "b": ""}]


def test_incremental_resume_appends_and_a_fresh_table_starts_anew(tmp_path):
    path = tmp_path / "t.csv"
    with IncrementalCsv(path, ["a"]) as table:
        table.add({"a": 1})
    with IncrementalCsv(path, ["a"], resume=True) as table:
        table.add({"a": 2})
    assert [r["a"] for r in read_rows(path)] == ["1", "2"]
    with IncrementalCsv(path, ["a"]) as table:
        table.add({"a": 3})
    assert [r["a"] for r in read_rows(path)] == ["3"]
    IncrementalCsv.rewrite(path, ["a"], [{"a": 9}, {"a": 8}])
    assert [r["a"] for r in read_rows(path)] == ["9", "8"]
    assert not (tmp_path / "t.csv.tmp").exists()
    assert read_rows(tmp_path / "missing.csv") == []


def test_sweep_recorder_writes_each_point_then_the_repaired_results(tmp_path):
    from testbed.cli.optimal import _CsvRecorder

    def sol(tf, v):
        return SimpleNamespace(sequence=("BRK", "SEA"), tf=tf, spec=SimpleNamespace(q0=math.radians(30)),
                               status="Solve_Succeeded", objective=v, final_velocity=v, durations=[tf / 2, tf / 2])

    seen = []
    rec = _CsvRecorder(str(tmp_path / "s.csv"), lambda done, total, s: seen.append((done, total)))
    rec(1, 2, sol(0.2, 1.5))
    rows = read_rows(tmp_path / "s.csv")
    assert [r["tf"] for r in rows] == ["0.2"] and rows[0]["q0_deg"] == "30" and rows[0]["durations"] == "[0.1, 0.1]"
    rec(2, 2, sol(0.4, 2.0))
    rec.finish([SimpleNamespace(solutions=[sol(0.2, 1.75), sol(0.4, 2.0)])])  # the repair raised point 1
    rows = read_rows(tmp_path / "s.csv")
    assert [(r["tf"], r["objective"]) for r in rows] == [("0.2", "1.75"), ("0.4", "2")]
    assert list(rows[0]) == _CsvRecorder.HEADER and seen == [(1, 2), (2, 2)]


def test_a_table_with_comment_lines_is_written_resumed_and_read(tmp_path):
    """A sweep's CSV has '#' lines above its header: `IncrementalCsv` writes them (the sweep had
    copied its atomic rewrite to keep them) and `read_rows` skips them (it had read '# ...' as
    the header)."""
    from testbed.report.incremental import IncrementalCsv, read_rows

    path = tmp_path / "t.csv"
    with IncrementalCsv(path, ["x", "y"], comments=["model: m.tb", "x [s]"]) as table:
        table.add({"x": 1, "y": "a"})
    assert path.read_text().splitlines()[:3] == ["# model: m.tb", "# x [s]", "x,y"]
    assert read_rows(path) == [{"x": "1", "y": "a"}]
    IncrementalCsv.rewrite(path, ["x", "y"], [{"x": 2, "y": "b"}], comments=["model: m.tb"])
    assert path.read_text().splitlines() == ["# model: m.tb", "x,y", "2,b"]
