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

Maps inside tasks share the cores.  The tasks of one map are taken one at a
time from a shared counter by its processes (a top-level map's helpers; a
nested map's own process and the helpers it forks).  This process runs no
task of a top-level map itself: its state stays as it was, as with a pool
(with it running tasks, `throw --experiment` took 99 s instead of 81 s and the
certified BRK->SEA solve 2.43 s instead of 2.30 s).  A `fork_map`
inside a task (the suffix sequence's own ladder and starts, run as one task
beside the sequence's ladder) was serial: when the other task finished first,
its core sat idle (0.8 s of a 2.7 s certified BRK->SEA solve).  Now a process
that waits for its helpers lends its core to the tree, and a nested map about
to run a task with more left over forks a helper onto a lent core (`_Tree`).
Which process runs a task never changes its result.

Ctrl-C is the top-level caller's: every helper ignores SIGINT and dies with the process that
forked it (``PR_SET_PDEATHSIG``), and the caller kills its helpers when it is interrupted, so
the command says "interrupted" once and leaves no process behind; `worker_pool` does the same
for the process pools of sweeps, searches and studies, and `interruptible` makes Ctrl-C inside
an Ipopt run or an integrator a KeyboardInterrupt in the process that runs it.

A command's process also remembers every Ctrl-C (`latch_ctrl_c`): CasADi converts a call's
Python arguments in Python functions called from C (``DM_from_array``), and a KeyboardInterrupt
raised there is taken by its overload resolution for a failed conversion; the solve had run on
to its end (exit 0) or stopped with "internal error: TypeError: Implicit conversion of symbolic
CasADi type".  `raise_if_interrupted` raises it again at the next map or Ipopt run, and the
command line says "interrupted" whatever ended the command.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing as mp
import os
import pickle
import shutil
import signal
import sys
import tempfile
import threading
from typing import Callable, Sequence, TypeVar

T = TypeVar("T")

_ONE: list = []  # `in_this_process` is active
_WARNED: list = []  # a bad TESTBED_WORKERS was said


#: the Ctrl-Cs this process has seen, and the process that listens for them (`latch_ctrl_c`)
_CTRL_C: list = []
_LATCH: list = []


@contextlib.contextmanager
def latch_ctrl_c():
    """Inside, this process's SIGINT handler raises KeyboardInterrupt, as Python's does, and
    remembers it, so that one swallowed by CasADi's argument conversion is raised again
    (`raise_if_interrupted`); the handler before is restored after.  A no-op off the main thread
    or where Ctrl-C is ignored (a shell's background job).

    >>> with latch_ctrl_c():
    ...     ctrl_c_seen()
    False
    """
    old = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or old in (signal.SIG_IGN, None):
        yield
        return

    def handler(signum, frame):
        _CTRL_C.append(signum)
        raise KeyboardInterrupt

    _CTRL_C.clear()
    _LATCH[:] = [os.getpid()]
    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        _LATCH.clear()


def ctrl_c_seen() -> bool:
    """Whether this process (a command's, with `latch_ctrl_c`) has seen a Ctrl-C."""
    return bool(_CTRL_C) and _LATCH == [os.getpid()]


def raise_if_interrupted() -> None:
    """KeyboardInterrupt if this command's process has seen a Ctrl-C (`latch_ctrl_c`)."""
    if ctrl_c_seen():
        raise KeyboardInterrupt


def keeps_ctrl_c(fn: Callable[..., T]) -> Callable[..., T]:
    """An entry point of the Python API (`solve_launch`, sweeps, searches, studies) that remembers
    every Ctrl-C while it runs, as the command line does (`latch_ctrl_c`): one that CasADi swallowed
    (a notebook's interrupt during an argument's conversion) is raised at the next map or Ipopt run,
    and at the latest when the call returns, instead of the call running on to its end.  Inside
    another such call, or the command line, it adds nothing.

    >>> keeps_ctrl_c(lambda x: x + 1)(1)
    2
    """
    @functools.wraps(fn)
    def entry(*args, **kwargs):
        if _LATCH == [os.getpid()] or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            # the command line's or an outer entry point's; or a program's own Ctrl-C handler, kept
            return fn(*args, **kwargs)
        with latch_ctrl_c():
            try:
                out = fn(*args, **kwargs)
            except Exception:
                if ctrl_c_seen():  # what a swallowed Ctrl-C left behind ("Implicit conversion ...")
                    raise KeyboardInterrupt from None
                raise
            raise_if_interrupted()
        return out

    return entry


def workers() -> int:
    """How many processes `fork_map` uses here (see the module docstring).

    >>> workers() >= 1
    True
    """
    if _ONE or mp.parent_process() is not None or threading.current_thread() is not threading.main_thread():
        return 1
    if "fork" not in mp.get_all_start_methods():
        return 1
    env = os.environ.get("TESTBED_WORKERS", "").strip()
    if env:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if n < 1:  # said once: it had silently meant one process
            if not _WARNED:
                _WARNED.append(env)
                print(f"warning: TESTBED_WORKERS={env!r} is not a whole number of at least 1; using 1",
                      file=sys.stderr)
            return 1
        return n
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return 2 if cores >= 2 else 1


@contextlib.contextmanager
def in_this_process():
    """Within it, `fork_map` runs every task here (``--workers 1``: one process, the same answers).

    >>> with in_this_process():
    ...     workers()
    1
    """
    _ONE.append(True)
    try:
        yield
    finally:
        _ONE.pop()


class _Tree:
    """The process tree of one top-level `fork_map`: a semaphore of idle cores.

    Every process of the tree that runs tasks holds a core; ``idle`` counts the
    others.  A process waiting for its helpers lends its core (releases one),
    and a process about to run a task of a map with tasks left over borrows an
    idle core for a helper that shares that map's remaining tasks.  So a map
    nested in a task (the suffix sequence's own starts inside the suffix task)
    spreads onto a core that another task has left idle.
    """

    def __init__(self, ctx):
        self.ctx = ctx
        self.idle = ctx.Semaphore(0)
        # results travel as files: a pickled Solution is larger than a pipe's buffer (64 KB),
        # and the process that reads a nested map's results runs tasks itself first, so a
        # helper writing its second result into the pipe blocked until then (0.5 s of a
        # certified solve's critical path on one core)
        shm = "/dev/shm"
        self.folder = tempfile.mkdtemp(prefix="testbed-map-",
                                       dir=shm if os.path.isdir(shm) and os.access(shm, os.W_OK) else None)

    def stash(self, value) -> str:
        """Write `value` to a file of this tree's; its name (a short message) for the pipe."""
        fd, path = tempfile.mkstemp(dir=self.folder, suffix=".pkl")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
        return path

    @staticmethod
    def unstash(path: str):
        with open(path, "rb") as f:
            value = pickle.load(f)
        os.unlink(path)
        return value


_TREE: _Tree | None = None


class _Map:
    """One map's shared state: the next task index and the results' queue."""

    def __init__(self, tree: _Tree, tasks):
        self.tasks = tasks
        self.next = tree.ctx.Value("i", 0)
        self.results = tree.ctx.SimpleQueue()
        # every helper of this map, also those a helper forked: each says on `results` when done
        self.spawned = tree.ctx.Value("i", 0)

    def take(self) -> int:
        with self.next.get_lock():
            i = self.next.value
            self.next.value += 1
        return i

    def left(self) -> bool:
        return self.next.value < len(self.tasks)


@contextlib.contextmanager
def _sigint_held():
    """Ctrl-C held back (blocked, not lost) while this thread forks: the child starts with it
    blocked and unblocks it once it ignores it (`_ignore_sigint`), so a Ctrl-C at the moment of
    a fork does not interrupt the child's start-up (a helper had printed multiprocessing's
    traceback from its bootstrap, "Process ForkProcess-2: ... KeyboardInterrupt"); here it is
    delivered when the fork is done."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _ignore_sigint() -> None:
    """In a forked helper or pool worker: Ctrl-C is its caller's; then let it through (ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _spawn(tree: _Tree, job: _Map):
    """Fork a helper that runs `job`'s remaining tasks, then gives its core back."""
    with job.spawned.get_lock():
        job.spawned.value += 1
    proc = tree.ctx.Process(target=_helper, args=(tree, job), daemon=False)
    try:
        with _sigint_held():
            proc.start()
    except BaseException:  # Ctrl-C held back during the fork, delivered here: the helper stops too
        if proc.pid is not None:
            proc.kill()
            proc.join()
        raise
    return proc


def _die_with_parent() -> None:
    """This helper is killed when the process that forked it ends, however it ends (Linux's
    ``PR_SET_PDEATHSIG``), so stopping a map's caller stops the whole tree; elsewhere a no-op."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _helper(tree: _Tree, job: _Map) -> None:
    global _TREE
    # Ctrl-C reaches every process of the terminal's group: the map's caller alone handles it
    # (it kills its helpers and says "interrupted"); a helper interrupted too had printed its
    # tracebacks while writing into the folder its caller had already removed
    _ignore_sigint()
    _die_with_parent()
    _TREE = tree
    subs = []
    try:
        subs = _loop(tree, job, lambda i, ok, value: job.results.put((i, ok, tree.stash(value))))
    finally:
        job.results.put(None)  # this helper is done
        tree.idle.release()
    # the helpers it forked die with it (`_die_with_parent`): it waits for them, on no core
    for proc in subs:
        proc.join()


def _loop(tree: _Tree, job: _Map, emit) -> list:
    """Run `job`'s tasks until none is left, borrowing idle cores for helpers; returns them."""
    helpers = []
    while True:
        i = job.take()
        if i >= len(job.tasks):
            return helpers
        if job.left() and tree.idle.acquire(block=False):
            helpers.append(_spawn(tree, job))
        try:
            emit(i, True, job.tasks[i]())
        except BaseException as exc:  # noqa: BLE001 -- raised in the map's caller
            emit(i, False, exc)


def _shared_map(tree: _Tree, tasks, forced: int = 0, here: bool = True,
                while_waiting: Callable[[], None] | None = None) -> list:
    """``[task() for task in tasks]`` with helpers on borrowed (and `forced` new) cores; `here`:
    this process runs tasks too (a nested map), else it only waits (the top-level map: its
    state stays what it was, as the tasks' caches die with the helpers) and runs
    `while_waiting` once the helpers are forked."""
    job = _Map(tree, tasks)
    out: dict = {}

    def keep(i, ok, value):
        out[i] = (ok, value)

    helpers: list = []
    failed = None
    try:
        for _ in range(min(forced, len(tasks))):  # in the try: a Ctrl-C between two forks stops the first
            helpers.append(_spawn(tree, job))
        if while_waiting is not None and not here:
            try:
                while_waiting()
            except Exception as exc:  # noqa: BLE001 -- raised once the helpers are collected
                failed = exc
        if here:
            helpers += _loop(tree, job, keep)
        lend = here  # a process that ran tasks holds a core
        if helpers:
            if lend:
                tree.idle.release()  # this core waits: lend it
            # until every task's result is in and every helper of the map (its helpers' own
            # helpers too, which report here) is done: counting only this process's helpers, a
            # helper's helper finishing first had ended the wait early (TESTBED_WORKERS=3:
            # "internal error: KeyError: 7"); once every result is in, no helper is forked any more
            done = 0
            while done < job.spawned.value or len(out) < len(tasks):
                msg = job.results.get()
                if msg is None:
                    done += 1
                else:
                    out[msg[0]] = (msg[1], tree.unstash(msg[2]))
            for proc in helpers:
                proc.join()
            if lend:
                tree.idle.acquire()  # and take one back before running on
    except BaseException:  # Ctrl-C in the map's caller: its helpers (and theirs, `_die_with_parent`) stop
        for proc in helpers:
            proc.kill()
            proc.join()
        raise
    if failed is not None:
        raise failed
    results = []
    for i in range(len(tasks)):
        ok, value = out[i]
        if not ok:
            raise value
        results.append(value)
    return results


@contextlib.contextmanager
def interruptible():
    """Around a long CasADi call (an Ipopt run): Ctrl-C stops it and is raised after it.

    CasADi turns the KeyboardInterrupt raised in its callbacks into its own exception, stops
    Ipopt (``NonIpopt_Exception_Thrown``) and returns: a solve interrupted in the process that
    runs it (``--workers 1``, a notebook) had gone on with the start counted as failed, to an
    answer without it; an interrupted integrator (the 1 kHz check) raised a RuntimeError.  In a
    worker, which leaves Ctrl-C to its caller, or off the main thread, nothing changes.

    >>> with interruptible():
    ...     pass
    """
    old = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or old in (signal.SIG_IGN, None):
        yield
        return
    hit = []

    def handler(signum, frame):
        hit.append(signum)
        _CTRL_C.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    stderr = sys.stderr
    sys.stderr = quiet = _WithoutInterruptWarning(stderr)
    try:
        yield
    except Exception:  # what CasADi made of it (an integrator: "the right-hand side routine failed")
        if hit:
            raise KeyboardInterrupt from None
        raise
    finally:
        signal.signal(signal.SIGINT, old)
        sys.stderr = stderr
        quiet.release()
    if hit:
        raise KeyboardInterrupt
    raise_if_interrupted()


class _WithoutInterruptWarning:
    """`sys.stderr` during an `interruptible` call: CasADi writes its own line about the
    KeyboardInterrupt it caught (``CasADi - <time> WARNING("KeyboardInterruptException")
    [ipopt_nlp.cpp]``, in many pieces) before testbed says ``interrupted``; that line is
    dropped, every other line passes on whole (a partial line at the end when released)."""

    MARK = "KeyboardInterruptException"

    def __init__(self, stream):
        self.stream = stream
        self.pending = ""

    def write(self, text: str) -> int:
        self.pending += text
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            if self.MARK not in line:
                self.stream.write(line + "\n")
        return len(text)

    def release(self) -> None:
        if self.pending and self.MARK not in self.pending:
            self.stream.write(self.pending)
        self.pending = ""

    def __getattr__(self, name):  # flush, fileno, encoding, ...: the stream's
        return getattr(self.stream, name)


def _pool_worker(initializer, initargs) -> None:
    _ignore_sigint()  # Ctrl-C is the pool's caller's (`worker_pool`)
    _die_with_parent()
    if initializer is not None:
        initializer(*initargs)


@contextlib.contextmanager
def worker_pool(workers: int, initializer: Callable | None = None, initargs: tuple = ()):
    """A `concurrent.futures.ProcessPoolExecutor` for a sweep's, a search's or a study's
    problems that stops with its caller: its workers leave Ctrl-C to the caller and die with it,
    and an exception in the block (Ctrl-C) kills them instead of waiting for their problems
    (interrupted, each had printed its traceback, and the search had run on for seconds).

    >>> with worker_pool(2) as pool:
    ...     sorted(pool.map(abs, [-2, 1]))
    [1, 2]
    """
    from concurrent.futures import ProcessPoolExecutor

    class Pool(ProcessPoolExecutor):
        def submit(self, *args, **kwargs):  # its workers are forked here, on demand
            with _sigint_held():
                return super().submit(*args, **kwargs)

    pool = Pool(workers, initializer=_pool_worker, initargs=(initializer, initargs))
    try:
        yield pool
    except BaseException:
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.kill()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def fork_map(tasks: Sequence[Callable[[], T]], n: int | None = None,
             while_waiting: Callable[[], None] | None = None) -> list[T]:
    """``[task() for task in tasks]``, spread over `n` processes (default `workers`).

    Results come back in task order; an exception in a task is raised here.
    With one worker or one task everything runs in this process, else in `n`
    forked helpers.  A `fork_map` called inside a task shares the cores of the
    same tree (`_Tree`): it runs its tasks in its own process and forks a helper
    onto a core another task has left idle, serially if none is.  `while_waiting`
    runs here once the helpers are under way (after the tasks without them).

    >>> fork_map([lambda: 1, lambda: 2, lambda: 3])
    [1, 2, 3]
    """
    global _TREE
    raise_if_interrupted()
    if _TREE is not None:  # inside a task of a map: idle cores only
        out = _shared_map(_TREE, tasks) if len(tasks) > 1 else [task() for task in tasks]
        if while_waiting is not None:
            while_waiting()
        return out
    n = workers() if n is None else n
    n = min(n, len(tasks))
    if n <= 1:
        out = [task() for task in tasks]
        if while_waiting is not None:
            while_waiting()
        return out
    _TREE = _Tree(mp.get_context("fork"))
    try:
        out = _shared_map(_TREE, tasks, forced=n, here=False, while_waiting=while_waiting)
        raise_if_interrupted()
        return out
    finally:
        shutil.rmtree(_TREE.folder, ignore_errors=True)
        _TREE = None
