"""Where the shipped data lives: the installed package's copies, else the checkout's.

A light module (no compiler, no sympy): the commands that only load compiled models
(`reproduce`, `testbed.model_cache`) find the shipped configs without importing the compiler.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

_ROOT = Path(__file__).resolve().parent


def data_path(name: str = "", package: str = "testbed.configs", folder: str = "configs") -> Path:
    """A file or folder of the shipped `folder` (configs/ by default; the installed package's
    `package`, or the checkout's folder beside the package).

    >>> data_path("bsa.tb").name
    'bsa.tb'
    """
    try:
        base = resources.files(package)
        candidate = base.joinpath(name) if name else base
        if candidate.is_file() or candidate.is_dir():
            return Path(str(candidate))
    except (ModuleNotFoundError, TypeError):
        pass
    return _ROOT.parent / folder / name if name else _ROOT.parent / folder


def user_cache(kind: str) -> Path | None:
    """The folder of this user's cache of `kind` (``models``: `testbed.model_cache`; ``native``:
    `testbed.optimal.native`), or None when ``TESTBED_CACHE=0``.

    ``TESTBED_CACHE_DIR`` moves the cache: the models are kept in it, the other kinds in a folder
    of that name inside it.  By default: ``$XDG_CACHE_HOME/testbed/<kind>``, or
    ``~/.cache/testbed/<kind>``.
    """
    if os.environ.get("TESTBED_CACHE", "1").strip().lower() in ("0", "no", "off", "false"):
        return None
    if os.environ.get("TESTBED_CACHE_DIR"):
        moved = Path(os.environ["TESTBED_CACHE_DIR"])
        return moved if kind == "models" else moved / kind
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "testbed" / kind
