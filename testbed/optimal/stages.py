"""What a long solve is doing now, for a status line: the optimizer says `stage`, a caller
listens with `reporting`.

A certified solve takes 2-10 s (a stiff chain, a three-phase sequence, the refinement of a
torque-source motor), during which ``testbed solve`` had shown nothing.  The optimizer names
its stages (the twin sequence globalized, each refinement grid, the 1 kHz check) and the
command line draws them as one transient line (`testbed.cli.optimal`).  Only the process that
set the listener hears it: the helpers forked by `testbed.optimal.parallel` inherit the
listener, but their stages (a suffix's own globalization) are not the solve's.

>>> seen = []
>>> with reporting(seen.append):
...     stage("globalizing BRK→SEA")
>>> stage("nobody listens"); seen
['globalizing BRK→SEA']
"""

from __future__ import annotations

import contextlib
import os
from typing import Callable, Iterator

_LISTENERS: list[tuple[int, Callable[[str], None]]] = []


@contextlib.contextmanager
def reporting(listener: Callable[[str], None]) -> Iterator[None]:
    """Call ``listener(text)`` for every `stage` said in this process while inside."""
    _LISTENERS.append((os.getpid(), listener))
    try:
        yield
    finally:
        _LISTENERS.pop()


def stage(text: str) -> None:
    """Say what the solve is doing now (nothing if no one in this process listens)."""
    if _LISTENERS and _LISTENERS[-1][0] == os.getpid():
        _LISTENERS[-1][1](text)
