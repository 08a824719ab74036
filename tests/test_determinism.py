"""The same request gives the same answer, run to run."""

import numpy as np
import pytest

from testbed.optimal.launch import make_spec
from testbed.optimal.globalize import optimize
from testbed.compiler import compile_text

from conftest import CONFIGS


def test_same_solve_twice_gives_identical_results():
    results = []
    for _ in range(2):
        model = compile_text((CONFIGS / "bsa.tb").read_text(), params="calibrated")  # fresh model and solver
        sol = optimize(model, make_spec(("BRK", "SEA"), tf=0.4))
        results.append((sol.objective, tuple(sol.durations), sol.w.copy()))
    assert results[0][0] == results[1][0]
    assert results[0][1] == results[1][1]
    np.testing.assert_array_equal(results[0][2], results[1][2])


def test_fork_map_keeps_task_order_and_raises_a_task_error():
    from testbed.optimal.parallel import fork_map

    assert fork_map([lambda i=i: i * i for i in range(5)], n=2) == [0, 1, 4, 9, 16]
    try:
        fork_map([lambda: 1, lambda: 1 / 0], n=2)
    except ZeroDivisionError:
        pass
    else:
        raise AssertionError("the worker's exception was lost")


def test_one_worker_and_two_give_the_same_certified_answer(monkeypatch):
    """Issue 9: the starts and the refinement's basins run on both cores; the answer must not move."""
    model = compile_text((CONFIGS / "bsa.tb").read_text(), params="calibrated")
    spec = make_spec(("BRK", "SEA"), tf=0.4)
    results = []
    for n in ("1", "2"):
        monkeypatch.setenv("TESTBED_WORKERS", n)
        sol = optimize(model, spec, n_starts=6, refine=True)
        results.append((sol.objective, tuple(sol.durations), sol.info["discretization"]["grid"],
                        [r["objective"] for r in sol.info["starts"]]))
    assert results[0] == results[1]


def _nested(k):
    import os
    import time

    from testbed.optimal.parallel import fork_map

    return fork_map([lambda j=j: (time.sleep(0.05), (k, j, os.getpid()))[1] for j in range(6)])


def test_a_map_inside_a_task_borrows_the_core_another_task_left_idle():
    from testbed.optimal.parallel import fork_map

    out = fork_map([lambda: "quick", lambda: _nested(1)], n=2)
    assert out[0] == "quick"
    assert [(k, j) for k, j, _ in out[1]] == [(1, j) for j in range(6)]  # task order kept
    assert len({pid for _, _, pid in out[1]}) > 1  # the nested tasks ran on both cores
    try:
        fork_map([lambda: "quick", lambda: fork_map([lambda: 1, lambda: 1 / 0, lambda: 2])], n=2)
    except ZeroDivisionError:
        pass
    else:
        raise AssertionError("a nested task's exception was lost")


def _nested_large(n_tasks):
    import os
    import time

    import numpy as np

    from testbed.optimal.parallel import fork_map

    time.sleep(0.2)  # the quick task's helper has given its core back by now
    return fork_map([lambda j=j: (time.sleep(0.3), (j, os.getpid(), np.zeros(40_000)))[1]
                     for j in range(n_tasks)])


def test_a_helper_with_large_results_does_not_wait_for_the_busy_caller():
    """A helper of a nested map keeps taking tasks while the map's own process runs tasks:
    its results (here 320 KB each, more than a pipe holds) no longer block it until the
    caller reads.  Before, the helper ran one task and the caller the other three."""
    import collections

    from testbed.optimal.parallel import fork_map

    out = fork_map([lambda: "quick", lambda: _nested_large(4)], n=2)
    assert [j for j, _, _ in out[1]] == list(range(4))
    assert all(a.shape == (40_000,) for _, _, a in out[1])
    per_process = collections.Counter(pid for _, pid, _ in out[1])
    assert sorted(per_process.values()) == [2, 2], per_process


def test_a_finished_tasks_core_goes_to_another_tasks_nested_map():
    """`run_parallel` (reproduce's chains of sweeps) maps its jobs with `fork_map`: when one
    job is done, its core runs the nested maps of another (here four 0.3 s tasks after a quick
    job: two processes), and `while_waiting` runs in the caller once, while the jobs run."""
    import collections
    import os

    from testbed.optimal.parallel import fork_map

    waited = []
    out = fork_map([lambda: "quick", lambda: _nested_large(4)], n=2,
                   while_waiting=lambda: waited.append(os.getpid()))
    assert waited == [os.getpid()] and out[0] == "quick"
    assert len(collections.Counter(pid for _, pid, _ in out[1])) == 2
    assert fork_map([lambda: 1], n=2, while_waiting=lambda: waited.append(0)) == [1] and waited[-1] == 0

    with pytest.raises(ZeroDivisionError):  # the caller's error, once the jobs are collected
        fork_map([lambda: 1, lambda: 2], n=2, while_waiting=lambda: 1 / 0)


def _nested_deep(k):
    import time

    from testbed.optimal.parallel import fork_map

    def inner(j):
        time.sleep(0.01 * (j % 3))
        return fork_map([lambda m=m: (k, j, m) for m in range(3)])

    return fork_map([lambda j=j: inner(j) for j in range(5)])


@pytest.mark.parametrize("n", [3, 4, 8])
def test_more_workers_than_two_keep_every_result(n):
    """TESTBED_WORKERS=3 (or more) had been "internal error: KeyError: 7": a helper's own helper
    reported done on the map's queue and ended its caller's wait before every result was in
    (and a helper that finished first had its helpers killed with it)."""
    from testbed.optimal.parallel import fork_map

    for _ in range(3):
        out = fork_map([lambda k=k: _nested_deep(k) for k in range(4)], n=n)
        assert out == [[[(k, j, m) for m in range(3)] for j in range(5)] for k in range(4)]


def test_a_bad_testbed_workers_is_said(monkeypatch, capsys):
    """TESTBED_WORKERS=abc, 1.5, 0 or -1 had silently meant one process."""
    import testbed.optimal.parallel as parallel

    monkeypatch.setattr(parallel, "_WARNED", [])
    monkeypatch.setenv("TESTBED_WORKERS", "abc")
    assert parallel.workers() == 1 and parallel.workers() == 1
    assert capsys.readouterr().err.count("TESTBED_WORKERS='abc' is not a whole number of at least 1") == 1
    monkeypatch.setenv("TESTBED_WORKERS", "3")
    assert parallel.workers() == 3
