"""Progress bars on stderr (rich) for the long commands: search, sweep, explore; a status line
for a single solve (`status_line`).

One helper, `progress_bar`, for every command: it draws only when the stream is a
terminal and the command is not quiet (``--quiet``, ``--json``), so piped or
redirected output never holds bar text, and rich is imported only when a bar is shown.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Callable, Iterator, TextIO

#: what a command calls after each finished item: (done, total, status text)
Update = Callable[[int, int, str], None]


def _silent(done: int, total: int, status: str = "") -> None:
    """The update of a bar that is not shown."""


def shows_progress(stream: TextIO | None = None, quiet: bool = False) -> bool:
    """True where a bar would be drawn: not quiet and `stream` (default stderr) is a terminal.

    >>> import io
    >>> shows_progress(io.StringIO())
    False
    """
    stream = sys.stderr if stream is None else stream
    return not quiet and bool(getattr(stream, "isatty", lambda: False)())


@contextmanager
def progress_bar(label: str, quiet: bool = False, stream: TextIO | None = None) -> Iterator[Update]:
    """A progress bar for one command; yields ``update(done, total, status="")``.

    The bar shows the label, done/total, elapsed time, the time remaining and the
    last status (e.g. the sequence just solved).  It is removed from neither the
    screen nor the log: the final state stays, as the hand-written bars did.

    Examples
    --------
    Not a terminal (a pipe, a file, a test): nothing is written.

    >>> import io
    >>> out = io.StringIO()
    >>> with progress_bar("sweep tf", stream=out) as update:
    ...     for k in range(1, 4):
    ...         update(k, 3, f"point {k}")
    >>> out.getvalue()
    ''
    """
    stream = sys.stderr if stream is None else stream
    if not shows_progress(stream, quiet):
        yield _silent
        return
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    console = Console(file=stream, force_terminal=True)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[status]}"))
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task(label, total=None, status="")

        def update(done: int, total: int, status: str = "") -> None:
            bar.update(task, completed=done, total=total, status=status)

        yield update


@contextmanager
def status_line(label: str, quiet: bool = False, stream: TextIO | None = None) -> Iterator[Callable[[str], None]]:
    """One transient line on stderr for a command without a count of items (a single solve):
    yields ``say(text)``, which shows ``label: text`` with the time since the start; the line
    is removed at the end.  It is redrawn only when something is said (no refresh thread: the
    solve forks helper processes, and a thread holding a lock across a fork can hang them).

    >>> import io
    >>> out = io.StringIO()
    >>> with status_line("solve", stream=out) as say:
    ...     say("globalizing BRK→SEA")
    >>> out.getvalue()
    ''
    """
    stream = sys.stderr if stream is None else stream
    if not shows_progress(stream, quiet):
        yield lambda text: None
        return
    import time

    from rich.console import Console
    from rich.live import Live
    from rich.text import Text

    start = time.perf_counter()
    console = Console(file=stream, force_terminal=True)
    with Live(Text(label), console=console, auto_refresh=False, transient=True) as live:
        def say(text: str) -> None:
            live.update(Text(f"{label}: {text}  ({time.perf_counter() - start:.1f} s)"), refresh=True)

        yield say
