"""Where the shipped data lives: the installed package's copies, else the checkout's.

A light module (no compiler, no sympy): the commands that only load compiled models
(`reproduce`, `testbed.model_cache`) find the shipped configs without importing the compiler.
"""

from __future__ import annotations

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
