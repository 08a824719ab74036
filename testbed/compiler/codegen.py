"""Optional C code of the model's CasADi Functions, compiled and checked against them."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np

from testbed.errors import RequestError
from testbed.model import CasadiModel


def c_names(model: CasadiModel) -> dict[str, str]:
    """The C symbol of each of the model's Functions, by its key in ``model.functions``.

    A key may hold characters no C identifier has (an arm's mode ``BRK|SEA``: ``f_BRK|SEA``);
    the symbol is the Function's own name (``f_BRK_SEA``), which CasADi keeps a valid
    identifier and writes into model.c.  The ``.casadi`` files keep the keys.

    >>> import testbed
    >>> model = testbed.compile_text("joint a: M-S-L\\njoint b: M-S-L on a\\na.L: Link(a = rigid)\\nb.L: Link(a = rigid)")
    >>> c_names(model)["f_SEA|SEA"]
    'f_SEA_SEA'
    """
    names = {key: fn.name() for key, fn in model.functions.items()}
    seen: dict[str, str] = {}
    for key, name in sorted(names.items()):
        if not _C_IDENTIFIER.fullmatch(name):
            raise RequestError(f"C code: function {key!r} is named {name!r}, not a C identifier")
        if name in seen:
            raise RequestError(f"C code: functions {seen[name]!r} and {key!r} would both be the C function {name!r}")
        seen[name] = key
    return names


_C_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def generate_c(model: CasadiModel, directory: str | Path, compile: bool = True, check_points: int = 20,
               seed: int = 0) -> dict:
    """Write ``model.c`` with every Function; if a C compiler exists, build ``model.so`` and
    check each compiled Function equal to its CasADi original at random points.

    Returns ``{"c": path, "so": path or None, "max_abs_diff": float or None}``.

    >>> import tempfile, testbed
    >>> model = testbed.compile_text("M-S-L\\nL: Link(a = rigid)")
    >>> res = generate_c(model, tempfile.mkdtemp(), compile=False)
    >>> res["c"].name, res["so"]
    ('model.c', None)
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    names = c_names(model)
    gen = ca.CodeGenerator("model.c", {"with_header": True})
    for name in sorted(model.functions):
        gen.add(model.functions[name])  # CasADi writes each under its Function's name, `names[name]`
    gen.generate(str(out) + "/")
    result = {"c": out / "model.c", "so": None, "max_abs_diff": None}
    cc = shutil.which("cc") or shutil.which("gcc")
    if not compile or cc is None:
        return result
    so = out / "model.so"
    proc = subprocess.run([cc, "-O2", "-fPIC", "-shared", str(out / "model.c"), "-o", str(so), "-lm"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RequestError(f"C compilation of {out / 'model.c'} failed: {proc.stderr.strip()[:500]}")
    result["so"] = so
    rng = np.random.default_rng(seed)
    worst = 0.0
    p0 = model.p0()
    for name, fn in sorted(model.functions.items()):
        compiled = ca.external(names[name], str(so))  # the symbol in model.so, not the model's key
        for _ in range(check_points):
            args = []
            for i in range(fn.n_in()):
                n = fn.size1_in(i)
                args.append(p0 * rng.uniform(0.5, 2.0, n) if fn.name_in(i) == "p" else rng.normal(size=n))
            a, b = fn.call(args), compiled.call(args)
            for va, vb in zip(a, b):
                worst = max(worst, _difference(ca.DM(va).full(), ca.DM(vb).full()))
    result["max_abs_diff"] = worst
    return result


def _difference(a: np.ndarray, b: np.ndarray) -> float:
    """The largest |a - b|, where a NaN or an infinity on one side only is an infinite difference
    (``max(0.0, nan)`` had been 0.0: a compiled function returning NaN passed the check); the
    same NaN or infinity on both sides is none.

    >>> _difference(np.array([1.0, np.nan]), np.array([1.5, np.nan])), _difference(np.array([np.nan]), np.array([0.0]))
    (0.5, inf)
    """
    same = (np.isnan(a) & np.isnan(b)) | (np.isinf(a) & (a == b))
    if np.any((np.isnan(a) | np.isnan(b) | np.isinf(a) | np.isinf(b)) & ~same):
        return math.inf
    with np.errstate(invalid="ignore"):  # inf - inf where both are the same infinity: masked
        d = np.abs(np.where(same, 0.0, a - b))
    return float(np.max(d, initial=0.0))
