"""Both cores for independent Ipopt runs: an ordered map over forked processes.

The globalization and the mesh refinement run many independent solves (the
starts of one problem, the suffix sequence beside the continuation ladder,
the near basins on a refined grid).  CasADi holds the GIL through an Ipopt
call, so threads do not help; `fork_map` forks workers instead.  A forked
worker inherits the parent's model and its built NLPs (no saving, loading or
re-transcribing), runs its share of the tasks and sends back their results
(`Solution` objects pickle).

One problem, one answer: every task is deterministic by itself (Ipopt's BLAS
is pinned to one thread) and the results come back in task order, so the
answer is the same with one worker or two.  `workers` decides how many:

* 1 unless this process may fork: the main thread of a top-level process
  (not a sweep's, search's or Dask's worker, nor one of `fork_map`'s own:
  they already fill the cores, and forking a process with running threads is
  unsafe), on a platform with ``fork``;
* there, ``TESTBED_WORKERS`` from the environment if set (1 turns forking
  off), else 2 with at least two usable cores.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
from typing import Callable, Sequence, TypeVar

T = TypeVar("T")

_TASKS: Sequence[Callable] | None = None


def workers() -> int:
    """How many processes `fork_map` uses here (see the module docstring).

    >>> workers() >= 1
    True
    """
    if mp.parent_process() is not None or threading.current_thread() is not threading.main_thread():
        return 1
    if "fork" not in mp.get_all_start_methods():
        return 1
    env = os.environ.get("TESTBED_WORKERS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return 2 if cores >= 2 else 1


def _run(i: int):
    return _TASKS[i]()


def fork_map(tasks: Sequence[Callable[[], T]], n: int | None = None) -> list[T]:
    """``[task() for task in tasks]``, spread over `n` forked processes (default `workers`).

    Results come back in task order; an exception in a task is raised here.
    With one worker or one task everything runs in this process.

    >>> fork_map([lambda: 1, lambda: 2, lambda: 3])
    [1, 2, 3]
    """
    global _TASKS
    n = workers() if n is None else n
    n = min(n, len(tasks))
    if n <= 1:
        return [task() for task in tasks]
    _TASKS = tasks
    try:
        with mp.get_context("fork").Pool(n) as pool:
            return pool.map(_run, range(len(tasks)), chunksize=1)
    finally:
        _TASKS = None
