"""The command line: `testbed compile | solve | sweep | reproduce | search | explore`."""

import os
import sys

try:
    from testbed.cli.main import EXIT_INTERRUPTED, main
except KeyboardInterrupt:  # Ctrl-C while the command loads (see testbed/__init__.py)
    print("interrupted", file=sys.stderr)
    raise SystemExit(130) from None

__all__ = ["main", "entry"]


def entry() -> int:
    """The ``testbed`` console script (and ``python -m testbed``): `main`, then, after Ctrl-C, a
    quiet interpreter shutdown.  "interrupted" is said; what Python's process pool may print as
    it exits then is not testbed's (CPython 3.11 can race closing a pool's wake-up pipe at exit:
    "Exception ignored in: <module 'threading'> ... OSError: [Errno 9] Bad file descriptor")."""
    code = main()
    if code == EXIT_INTERRUPTED:
        try:
            sys.stderr.flush()
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stderr.fileno())
        except (OSError, ValueError):  # pragma: no cover - stderr without a file descriptor
            pass
    return code
