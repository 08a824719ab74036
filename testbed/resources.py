"""Where the shipped data lives: the installed package's copies, else the checkout's.

A light module (no compiler, no sympy): the commands that only load compiled models
(`reproduce`, `testbed.model_cache`) find the shipped configs without importing the compiler.
"""

from __future__ import annotations

import os
import re
import shutil
import time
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
    of that name inside it.  By default: ``$XDG_CACHE_HOME/testbed/<kind>`` (an absolute one), or
    ``~/.cache/testbed/<kind>``; None where there is no home folder either.
    """
    if os.environ.get("TESTBED_CACHE", "1").strip().lower() in ("0", "no", "off", "false", "disable", "disabled"):
        return None
    if os.environ.get("TESTBED_CACHE_DIR"):
        moved = Path(os.path.expanduser(os.environ["TESTBED_CACHE_DIR"]))  # '~/x' quoted: the home's
        return moved if kind == "models" else moved / kind
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    if os.path.isabs(xdg):  # a relative one is ignored, as the XDG specification says
        return Path(xdg) / "testbed" / kind
    home = os.path.expanduser("~")
    if os.environ.get("HOME") == "" or not os.path.isabs(home) or not os.path.isdir(home):
        return None  # HOME empty (Python reads it as /) or missing: no cache, not /.cache
        return None
    return Path(home) / ".cache" / "testbed" / kind


#: the entries a cache keeps, the most recently used: a compiled model is about 110 KB, a native
#: library about 30 KB (a sweep or an arm's experiment adds a few dozen of either)
CACHE_KEEP = {"models": 200, "native": 400}

_ENTRY = re.compile(r"[0-9a-f]{32}(\.so)?")
#: a folder an entry is written in before it is renamed into place (``.<key>-...``)
_ASIDE = re.compile(r"\.[0-9a-f]{32}-.*")
#: one left this long ago is a leftover of an interrupted compile or store [s]
ASIDE_AGE = 3600.0


def mark_used(entry: Path) -> None:
    """Note that a cache entry was just used (its mtime: `prune_cache` keeps the recent ones)."""
    try:
        os.utime(entry)
    except OSError:
        pass


def prune_cache(kind: str, keep: int | None = None) -> int:
    """Remove all but the `keep` (``CACHE_KEEP[kind]``) most recently used entries of the cache
    `kind` (`user_cache`); other files and folders in it are left alone.  Returns how many were
    removed.  A process that was about to load a removed entry compiles it again (a cache
    miss), so pruning while others run is safe.  The folders entries are written in before
    they are renamed into place go too once they are `ASIDE_AGE` old (an interrupted run's).
    """
    folder = user_cache(kind)
    keep = CACHE_KEEP[kind] if keep is None else keep
    if folder is None or not folder.is_dir():
        return 0
    entries, stale = [], []
    for entry in folder.iterdir():
        try:
            if _ENTRY.fullmatch(entry.name):
                entries.append((entry.stat().st_mtime, entry))
            elif _ASIDE.fullmatch(entry.name) and entry.stat().st_mtime < time.time() - ASIDE_AGE:
                stale.append((0.0, entry))
        except OSError:  # removed meanwhile
            pass
    entries.sort(reverse=True)
    removed = 0
    for _, entry in entries[keep:] + stale:
        try:
            shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
            removed += 1
        except OSError:
            pass
    return removed


def read_yaml(text: str, path: str):
    """YAML `text` (of the file `path`) as Python data, with a key given twice in one mapping
    refused (plain YAML keeps the last silently: a parameter set with ``K:`` twice gave the
    second value).  Raises ValueError with ``path:line:column: what`` for a syntax error or a
    repeated key.

    >>> read_yaml("a: 1\\nb: [2, 3]\\n", "x.yaml")
    {'a': 1, 'b': [2, 3]}
    >>> read_yaml("a: 1\\nb:\\n  c: 2\\n  c: 3\\n", "x.yaml")
    Traceback (most recent call last):
    ValueError: x.yaml:4:3: key 'c' is given twice (first on line 3)
    """
    import yaml  # here: the light paths that import this module never read YAML

    class Loader(yaml.SafeLoader):
        """The safe loader, refusing a repeated key."""

    def mapping(loader, node):
        first: dict = {}
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = loader.construct_object(key_node)
                if key in first:
                    mark = key_node.start_mark
                    raise ValueError(f"{path}:{mark.line + 1}:{mark.column + 1}: key {key!r} is given twice "
                                     f"(first on line {first[key] + 1})")
                first[key] = key_node.start_mark.line
        yield from yaml.SafeLoader.construct_yaml_map(loader, node)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    try:
        return yaml.load(text, Loader=Loader)  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else path
        raise ValueError(f"{where}: invalid YAML: {getattr(exc, 'problem', None) or exc}") from None
