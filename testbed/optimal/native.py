"""Native code for the NLP's interval Functions: compiled C in place of CasADi's SX virtual machine.

A mapped NLP (`testbed.optimal.transcription.Ocp`, `testbed.optimal.structured`) spends its
evaluations in three small Functions per phase: one interval's collocation and path rows, their
Jacobian and the Hessian of their weighted sum.  CasADi evaluates SX Functions with a virtual
machine that interprets one instruction at a time; for the BSA's launch that was 21 % of an
Ipopt iteration (1.33 ms), and the same Functions as compiled C take 1.4 % of a 1.00 ms one.

`native` writes the Functions as C (`casadi.CodeGenerator`), compiles them into one shared
library with the system's C compiler and loads them back (`casadi.external`).  The C performs
the virtual machine's operations in its order, in IEEE double precision with no contraction into
fused multiply-adds (``-ffp-contract=off``), so the values are the same bits (tested): Ipopt takes
the same iterations to the same optimum whether or not a compiler is there, and the answers of
two machines do not depend on it.

The libraries are kept on disk under a hash of their C source (``native/`` beside the compiled
models of `testbed.model_cache`, see `testbed.resources.user_cache`): a grid is compiled once
per machine (0.2 s per phase; the phases of one NLP at the same time, `native_all`, each
compiler a process of its own), later commands load it in a millisecond.  With
``TESTBED_CACHE=0`` they go to a temporary folder of the process.  The folder keeps the 400
libraries used last (`testbed.resources.prune_cache`).  Where no C compiler works
(``CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH), or with ``TESTBED_NATIVE=0``, the
Functions are returned as they are and CasADi's virtual machine evaluates them: the same values,
slower.  `status` says which.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import casadi as ca

from testbed.resources import mark_used, prune_cache, user_cache

#: compiler flags: optimized, position independent, no fused multiply-adds (bit-identical values)
FLAGS = ("-O1", "-shared", "-fPIC", "-ffp-contract=off")

_LOADED: dict[str, list[ca.Function]] = {}  # source hash -> the loaded Functions
_STATE = {"compiler": None, "failure": None, "compiled": 0, "loaded": 0, "scratch": None}


def enabled() -> bool:
    """Native code unless ``TESTBED_NATIVE=0`` (or ``no``/``off``/``false``)."""
    return os.environ.get("TESTBED_NATIVE", "1").strip().lower() not in ("0", "no", "off", "false")


def status() -> str:
    """One line: whether the interval Functions run as native code, and why not."""
    if not enabled():
        return "native code off (TESTBED_NATIVE=0): CasADi's virtual machine evaluates the NLP"
    if _STATE["failure"]:
        return f"native code unavailable ({_STATE['failure']}): CasADi's virtual machine evaluates the NLP"
    return (f"native code: {_STATE['compiled']} libraries compiled, {_STATE['loaded']} loaded "
            f"with {_compiler() or 'no compiler'}")


def native(functions: Sequence[ca.Function]) -> list[ca.Function]:
    """`functions` as compiled C (one shared library), or `functions` themselves where native
    code is off or no C compiler works.  Each returned Function has the name, inputs and outputs
    of its original and gives the same values; the first (an NLP's interval rows, whose derivatives
    `testbed.optimal.structured` assembles itself) gets CasADi's finite differences as its
    derivative only so that `casadi.nlpsol` can build its unused multiplier function
    (``calc_lam_p`` is off: nothing evaluates them).

    >>> fast = native([interval, jac, hess])      # doctest: +SKIP
    """
    return native_all([functions])[0]


def native_all(groups: Sequence[Sequence[ca.Function]]) -> list[list[ca.Function]]:
    """`native` of several groups of Functions (one library each), the libraries that are not in
    the folder yet compiled at the same time: an NLP's phases, or an arm's, on both cores the
    first time their grid is seen (the compiler runs as a process of its own).

    >>> rows, jac, hess = native_all([[interval, jac, hess]])[0]      # doctest: +SKIP
    """
    groups = [list(g) for g in groups]
    if not enabled() or _STATE["failure"]:
        return groups
    planned = [_key(g) if g else None for g in groups]
    running: dict[str, _Compile] = {}
    try:
        for group, plan in zip(groups, planned):
            if plan is not None and plan[0] not in _LOADED and plan[0] not in running \
                    and not (_folder() / f"{plan[0]}.so").is_file():
                running[plan[0]] = _Compile(*plan)
        out = []
        for group, plan in zip(groups, planned):
            if plan is None:
                out.append(group)
                continue
            key, source = plan
            if key not in _LOADED:
                library = running.pop(key).result() if key in running else _library(key, source)
                if not intact(library):  # cut short after it was checked or compiled: once more
                    library.unlink(missing_ok=True)
                    library = _library(key, source)
                try:
                    _LOADED[key] = _load(group, library)
                except RuntimeError:  # a damaged file in the folder: compiled again once
                    library.unlink(missing_ok=True)
                    _LOADED[key] = _load(group, _library(key, source))
            out.append(_LOADED[key])
        return out
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        text = str(exc).strip()
        _STATE["failure"] = text.splitlines()[0][:200] if text else type(exc).__name__
        return groups
    finally:
        for job in running.values():  # left by a failure: stopped, their folders removed
            job.cancel()


def _key(functions: list[ca.Function]) -> tuple[str, str]:
    """The library's key and C source."""
    gen = ca.CodeGenerator("testbed_native", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump()
    # the machine's architecture too: a cache folder shared between machines (an NFS home) keeps
    # one library per architecture instead of replacing the other's
    tag = f"{sys.platform} {platform.machine()} {' '.join(FLAGS)}"
    return hashlib.sha256(tag.encode() + b"\0" + source.encode()).hexdigest()[:32], source


def _load(functions: list, library: Path) -> list:
    loaded = [ca.external(f.name(), str(library), {"enable_fd": i == 0}) for i, f in enumerate(functions)]
    _STATE["loaded"] += 1
    return loaded


def _compiler() -> str | None:
    if _STATE["compiler"] is None:
        names = [os.environ["CC"].split()[0]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
        _STATE["compiler"] = next((p for p in map(shutil.which, names) if p), "")
    return _STATE["compiler"] or None


def _folder() -> Path:
    folder = user_cache("native")
    if folder is not None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if os.access(folder, os.W_OK):
                return folder
        except OSError:
            pass
    if _STATE["scratch"] is None:  # no cache: a folder of this process, removed at its exit
        _STATE["scratch"] = tempfile.mkdtemp(prefix="testbed-native-")
        owner = os.getpid()
        atexit.register(lambda: os.getpid() == owner and shutil.rmtree(_STATE["scratch"], ignore_errors=True))
    return Path(_STATE["scratch"])


def _library(key: str, source: str) -> Path:
    """The shared library of `source`: from the folder if there (and whole), else compiled into it."""
    library = _folder() / f"{key}.so"
    if library.is_file():
        if intact(library):
            mark_used(library)
            return library
        library.unlink(missing_ok=True)  # cut short (a full disk, an interrupted copy): compiled again
    return _Compile(key, source).result()


def intact(library: Path) -> bool:
    """False for an ELF library cut short: its program or section header table ends beyond the
    file.  Loading such a file is not an error CasADi can raise: the process dies of SIGBUS when
    the loader touches the missing pages (a truncated library in the cache had crashed every run,
    exit 135, without a word).  Other damage (not an ELF file at all) is `ca.external`'s error.

    >>> intact(Path("/nonexistent.so"))
    False
    """
    try:
        size = library.stat().st_size
        with open(library, "rb") as f:
            head = f.read(64)
    except OSError:
        return False
    if head[:4] != b"\x7fELF" or len(head) < 52:
        return True  # not ELF (another platform's format, or garbage `ca.external` refuses)
    order = "<" if head[5] == 1 else ">"
    import struct

    if head[4] == 2 and len(head) >= 64:  # 64-bit
        phoff, shoff = struct.unpack_from(order + "QQ", head, 0x20)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(order + "HHHH", head, 0x36)
    else:  # 32-bit
        phoff, shoff = struct.unpack_from(order + "II", head, 0x1C)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(order + "HHHH", head, 0x2A)
    return phoff + phentsize * phnum <= size and shoff + shentsize * shnum <= size


class _Compile:
    """One library compiled by the C compiler as a process of its own, into a folder beside the
    cache's and renamed into place when done (a concurrent reader never loads half a file)."""

    def __init__(self, key: str, source: str):
        cc = _compiler()
        if cc is None:
            raise OSError("no C compiler (set CC, or install cc, gcc or clang)")
        self.cc, self.library = cc, _folder() / f"{key}.so"
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=self.library.parent))
        c_file, self.built = self.tmp / "functions.c", self.tmp / "functions.so"
        try:
            c_file.write_text(source)
            self.proc = subprocess.Popen([cc, *FLAGS, "-o", str(self.built), str(c_file), "-lm"],
                                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        except BaseException:  # a full disk: nothing is left aside (it had stayed for an hour)
            shutil.rmtree(self.tmp, ignore_errors=True)
            raise

    def result(self) -> Path:
        """Wait for the compiler; the library's path (`OSError` with its message if it failed)."""
        try:
            output, _ = self.proc.communicate()
            if self.proc.returncode != 0 or not self.built.is_file():
                raise OSError(f"{Path(self.cc).name} failed: {output.strip()[:200]}")
            os.replace(self.built, self.library)
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
        _STATE["compiled"] += 1
        prune_cache("native")
        return self.library

    def cancel(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate()
        shutil.rmtree(self.tmp, ignore_errors=True)
