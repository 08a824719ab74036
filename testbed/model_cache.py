"""Compiled models kept on disk, so a command does not derive the same model twice.

Compiling a .tb file costs about 0.9 s (sympy, pint and lark imported, the
equations derived), more than the rest of a `testbed solve` start-up.  The
commands that only need the CasADi model (`solve`, `sweep`, `search`,
`reproduce`, `explore`, `throw`, ...) call `compile_cached`: the model is saved
once (`CasadiModel.save`, the format `testbed compile -o DIR` writes) under a key
of everything the compile reads, and loaded from there (2 ms) the next time.

The key is a SHA-256 over: the .tb file's path and bytes, the parameter set
(its name, and a YAML file's bytes), the user's library files' bytes, the
hysteresis flag, every file the compiler ships (configs/, the grammar), the
compiler's own source files and the testbed and CasADi versions.  A change to
any of them compiles afresh; so a cached model is always the one the compiler
would derive now.  Bad input is never cached: errors come from the compiler, with
file, line and column, every time.  Each entry carries the SHA-256 of every file
it holds (``checksums.sha256``, written with it), checked before it is loaded
(under 1 ms): an entry changed since (a damaged disk, an edit) is compiled afresh
and replaced, never loaded as a model the compiler did not derive.

``TESTBED_CACHE=0`` turns the cache off; ``TESTBED_CACHE_DIR`` moves it (default
``$XDG_CACHE_HOME/testbed/models`` or ``~/.cache/testbed/models``).  An
unwritable folder only means no caching.  The folder keeps the models used last
(`testbed.resources.prune_cache`: 200; a model is about 110 KB).
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
from pathlib import Path
from typing import Sequence

from testbed.model import CasadiModel, load_model
from testbed.resources import data_path, mark_used, prune_cache, user_cache

_ROOT = Path(__file__).resolve().parent


def cache_dir() -> Path | None:
    """Where cached models live; None when ``TESTBED_CACHE=0``."""
    return user_cache("models")


def _shipped_files() -> list[Path]:
    """The compiler's inputs that come with the package: sources, grammar, library, parameter sets."""
    files = sorted((_ROOT / "compiler").glob("*.py")) + [_ROOT / "model.py", _ROOT / "errors.py"]
    for package, folder in (("testbed.configs", "configs"), ("testbed.grammars", "grammars")):
        base = data_path("", package, folder)
        files += sorted(f for f in base.rglob("*") if f.suffix in (".yaml", ".yml", ".lark"))
    return files


def model_key(path: str | Path, params: str | None = None, hysteresis: bool = False,
              libraries: Sequence[str | Path] = ()) -> str | None:
    """The cache key of a compile, or None if an input cannot be read (then the compiler
    reports it)."""
    import casadi

    from testbed import __version__

    h = hashlib.sha256()

    def add(label: str, data: bytes) -> None:
        h.update(label.encode() + b"\0" + len(data).to_bytes(8, "little") + data)

    try:
        add("versions", f"{__version__} {casadi.__version__}".encode())
        add("path", str(Path(path).resolve()).encode())
        add("source", Path(path).read_bytes())
        add("params", repr(params).encode())
        if params is not None:
            candidate = Path(params)
            if candidate.suffix in (".yaml", ".yml") or candidate.parent != Path("."):
                add("params file", candidate.read_bytes())
        add("hysteresis", b"1" if hysteresis else b"0")
        for lib in libraries:
            add("library", str(Path(lib).resolve()).encode() + b"\0" + Path(lib).read_bytes())
        for f in _shipped_files():
            add("shipped " + f.name, f.read_bytes())
    except OSError:
        return None
    return h.hexdigest()[:32]


def compile_cached(path: str | Path, params: str | None = None, hysteresis: bool = False,
                   libraries: Sequence[str | Path] = ()) -> CasadiModel:
    """`testbed.compiler.compile_file`, through the on-disk cache (see the module docstring)."""
    folder = cache_dir()
    key = model_key(path, params, hysteresis, libraries) if folder is not None else None
    if key is not None and _cached(folder / key):
        try:
            model = load_model(folder / key) if _intact(folder / key) else None
        except Exception:  # a damaged entry
            model = None
        if model is not None:
            mark_used(folder / key)
            # the key holds the resolved path: the entry may have been made through another spelling
            # of it (an absolute path), and the outputs name the file as this command was given it
            model.name = model.source = str(path)
            return model
        shutil.rmtree(folder / key, ignore_errors=True)  # changed or damaged: compiled afresh, replaced
    from testbed.compiler import compile_file

    model = compile_file(path, params=params, hysteresis=hysteresis, libraries=tuple(libraries))
    if key is not None:
        _store(model, folder, key)
        prune_cache("models")
    return model


def _cached(entry: Path) -> bool:
    """Whether `entry` holds a saved model; False also where the folder cannot be read (an
    unreadable cache, a name too long for the file system: they had stopped the command)."""
    try:
        return (entry / "model.json").is_file()
    except OSError:
        return False


CHECKSUMS = "checksums.sha256"


def _digests(entry: Path) -> dict[str, str]:
    """SHA-256 of every file in `entry` but the checksum file, by its path in it."""
    return {f.relative_to(entry).as_posix(): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(entry.rglob("*")) if f.is_file() and f.name != CHECKSUMS}


def _seal(entry: Path) -> None:
    """Write `entry`'s checksum file (``sha256sum`` format)."""
    lines = [f"{digest}  {name}" for name, digest in _digests(entry).items()]
    (entry / CHECKSUMS).write_text("\n".join(lines) + "\n")


def _intact(entry: Path) -> bool:
    """Whether `entry` holds exactly the files its checksum file lists, with those contents."""
    try:
        listed = dict(reversed(line.split("  ", 1)) for line in (entry / CHECKSUMS).read_text().splitlines() if line)
        return listed == _digests(entry)
    except (OSError, ValueError):
        return False


def _store(model: CasadiModel, folder: Path, key: str) -> None:
    """Save `model` as ``folder/key`` (written aside and renamed: a reader never sees half).
    Any failure only means no caching: CasADi's ``Function.save`` raises a RuntimeError where the
    system refuses a file (a path too long, not UTF-8), which had been an internal error; a folder
    of an earlier entry without its ``model.json`` (a full disk) is replaced, not kept forever."""
    tmp = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=folder))
        model.save(tmp)
        _seal(tmp)
        if (folder / key).is_dir() and not _cached(folder / key):  # damaged: this one replaces it
            shutil.rmtree(folder / key, ignore_errors=True)
        try:
            tmp.rename(folder / key)
            tmp = None
        except OSError:  # another process stored it first
            pass
    except (OSError, RuntimeError):
        pass
    finally:
        if tmp is not None:  # what was written aside goes (a full disk had left it for an hour)
            shutil.rmtree(tmp, ignore_errors=True)
