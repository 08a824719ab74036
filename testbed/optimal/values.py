"""Request values from text: one angle or time (``30deg``, ``200ms``) and ranges of them.

The command line (``--q0 30deg``, ``sweep --tf 0.1:1.0:0.1``) and study YAML files
(``S.K: "5:30:5"``) read values through this one parser, so a range means the same
everywhere: ``START:STOP:STEP`` with STOP included, or a comma list.  It lives in
`testbed.optimal`, the lowest layer that both `testbed.cli` and `testbed.studies`
import.
"""

from __future__ import annotations

import math
import re

from testbed.errors import RequestError

__all__ = ["parse_value", "parse_values", "inclusive_range", "once"]

#: unit suffix -> SI factor
_UNITS = {"": 1.0, "rad": 1.0, "deg": math.pi / 180, "s": 1.0, "ms": 1e-3}
#: which suffixes each kind of value accepts
_KIND_UNITS = {"angle": ("", "rad", "deg"), "time": ("", "s", "ms"), "number": ("",)}
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_EXAMPLE = {"angle": "30deg or 0.52rad", "time": "1.0 or 1.0s or 500ms", "number": "2.5 or 1e-3"}


def parse_value(text: str, what: str, kind: str = "angle") -> float:
    """``30deg``, ``0.5 rad``, ``0.5`` (SI: rad or s), ``200ms`` -> SI float.

    `kind` is ``angle``, ``time`` or ``number`` (a bare SI number, no unit).

    >>> round(parse_value("30deg", "q0"), 6)
    0.523599
    >>> parse_value("200ms", "--tf", "time")
    0.2
    >>> parse_value("30deg", "--tf", "time")
    Traceback (most recent call last):
    testbed.errors.RequestError: --tf: '30deg' has the wrong unit for a time
    """
    m = re.fullmatch(rf"\s*({_NUM})\s*([a-z]*)\s*", str(text))
    if not m or m.group(2) not in _UNITS:
        raise RequestError(f"{what}: cannot read {text!r}; write e.g. {_EXAMPLE[kind]}")
    unit = m.group(2)
    if unit not in _KIND_UNITS[kind]:
        article = {"angle": "an angle", "time": "a time", "number": "a plain number"}[kind]
        raise RequestError(f"{what}: {text!r} has the wrong unit for {article}")
    value = float(m.group(1)) * _UNITS[unit]
    if kind == "angle" and unit == "" and abs(value) > 2 * math.pi:
        raise RequestError(f"{what}: a bare {text.strip()} is read as radians ({math.degrees(value):.0f} deg); "
                           f"write {text.strip()}deg for degrees")
    return value


def inclusive_range(start: float, stop: float, step: float, what: str = "range") -> list[float]:
    """``start, start + step, ..., stop`` (stop included up to rounding), rounded to 12 digits.

    >>> inclusive_range(5, 30, 5)
    [5.0, 10.0, 15.0, 20.0, 25.0, 30.0]
    >>> inclusive_range(0.1, 0.3, 0.1)
    [0.1, 0.2, 0.3]
    """
    start, stop, step = float(start), float(stop), float(step)
    if not step > 0 or stop < start:
        raise RequestError(f"{what}: a range needs START <= STOP and STEP > 0, got {start:g}:{stop:g}:{step:g}")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    return [round(start + i * step, 12) for i in range(n)]


def parse_values(text: str, what: str, kind: str) -> list[float]:
    """``START:STOP:STEP[unit]`` (inclusive) or a comma list -> SI floats.

    >>> parse_values("0.1:0.3:0.1", "tf", "time")
    [0.1, 0.2, 0.3]
    >>> [round(math.degrees(v), 9) for v in parse_values("10, 20deg", "q0", "angle")]
    [10.0, 20.0]
    >>> [round(math.degrees(v), 9) for v in parse_values("10deg:30deg:10deg", "q0", "angle")]
    [10.0, 20.0, 30.0]
    >>> parse_values("5:1:1", "S.K", "number")
    Traceback (most recent call last):
    testbed.errors.RequestError: S.K: range '5:1:1' needs START <= STOP and STEP > 0
    >>> parse_values("500ms, 0.5s", "--tf", "time")
    Traceback (most recent call last):
    testbed.errors.RequestError: --tf: '0.5s' is the same value as '500ms' (values 1 and 2 of '500ms, 0.5s'); give each point once
    """
    text = str(text).strip()
    m = re.fullmatch(rf"({_NUM})\s*:\s*({_NUM})\s*:\s*({_NUM})\s*([a-z]*)", text)
    each = re.fullmatch(rf"({_NUM})\s*([a-z]+)\s*:\s*({_NUM})\s*([a-z]+)\s*:\s*({_NUM})\s*([a-z]+)", text)
    if not m and ":" in text and not each:
        raise RequestError(f"{what}: cannot read {text!r}; a range is START:STOP:STEP, e.g. 0.1:1.0:0.1 "
                           f"(a unit after the step applies to all three, or give it on each)")
    if m or each:
        # a unit once after the step, or on each of the three (which may differ: 0.5s:1s:100ms)
        parts = [m.group(i) + m.group(4) for i in (1, 2, 3)] if m else \
            [each.group(i) + each.group(i + 1) for i in (1, 3, 5)]
        a, b, st = (parse_value(x, what, kind) for x in parts)
        if st <= 0 or b < a:
            raise RequestError(f"{what}: range {text!r} needs START <= STOP and STEP > 0")
        return inclusive_range(a, b, st, what)
    unit = re.search(r"[a-z]+$", text)
    suffix = unit.group(0) if unit else ""
    items = [x for x in text[: len(text) - len(suffix)].split(",") if x.strip()]
    if not items and suffix:  # a word, not a unit after numbers
        raise RequestError(f"{what}: cannot read {text!r}; write e.g. {_EXAMPLE[kind]}")
    if not items:
        raise RequestError(f"{what}: no values in {text!r}")
    values = [parse_value(x.strip() + suffix if not re.search(r"[a-z]$", x.strip()) else x, what, kind)
              for x in items]
    once(values, [x.strip() for x in items[:-1]] + [items[-1].strip() + suffix], what, repr(text))
    return values


def once(values: list[float], written: list[str], what: str, source: str) -> None:
    """Refuse a list that gives one point twice (``--tf 0.3,0.3``, ``500ms, 0.5s``): it would be
    solved and tabulated twice.  `written`: each value as the user wrote it, for the message.

    >>> once([0.1, 0.2, 0.1], ["0.1", "0.2", "0.1"], "--tf", "'0.1,0.2,0.1'")
    Traceback (most recent call last):
    testbed.errors.RequestError: --tf: '0.1' is given twice (values 1 and 3 of '0.1,0.2,0.1'); give each point once
    """
    for i, v in enumerate(values):
        j = next((j for j in range(i) if math.isclose(values[j], v, rel_tol=1e-9, abs_tol=1e-12)), None)
        if j is not None:
            a, b = written[j], written[i]
            same = f"{a!r} is given twice" if a == b else f"{b!r} is the same value as {a!r}"
            raise RequestError(f"{what}: {same} (values {j + 1} and {i + 1} of {source}); give each point once")
