"""Units: values written with units (``15 N*m/rad``) become SI magnitudes, checked by pint."""

from __future__ import annotations

import functools
import math

from testbed.errors import LibraryError, SourcePosition, UnitError


@functools.lru_cache(maxsize=1)
def registry():
    import pint  # imported lazily: building the registry is the slow part

    try:
        return pint.UnitRegistry(cache_folder=":auto:")
    except Exception:  # pragma: no cover - read-only cache location
        return pint.UnitRegistry()


def to_si(number: float, unit: str | None, target: str, what: str,
          pos: SourcePosition | None = None, source: str | None = None) -> float:
    """Convert ``number unit`` to the magnitude in `target` units.

    `unit` None means the number is already in `target` (allowed only for
    dimensionless targets; a dimensional value without a unit is an error).
    A `target` that pint cannot read is the library's defect: `LibraryError`.

    >>> round(to_si(30, "deg", "rad", "q0"), 6)
    0.523599
    """
    if not math.isfinite(number):
        raise UnitError(f"{what} must be a finite number, got {number}", pos, source)
    if unit is None:
        if target in ("", "dimensionless") or _dimensionless(target):
            return float(number)
        raise UnitError(f"{what} needs a unit, e.g. `{number:g} {target}`", pos, source)
    ureg = registry()
    try:
        want = ureg.Quantity(1, target or "dimensionless").dimensionality
    except Exception as exc:  # the target comes from the library: its unit string is the defect
        raise LibraryError(f"the library gives {what} the unit {target!r}, which cannot be read: {exc}") from None
    try:
        quantity = ureg.Quantity(number, unit)
    except Exception as exc:  # pint raises several unrelated classes for bad units
        raise UnitError(f"cannot read unit {unit!r} of {what}: {exc}", pos, source) from None
    try:
        return float(quantity.to(target or "dimensionless").magnitude)
    except Exception:
        raise UnitError(
            f"{what} = {number:g} {unit} has dimension {quantity.dimensionality}, "
            f"but {what} needs {want} (e.g. {target})",
            pos,
            source,
        ) from None


def _dimensionless(unit: str) -> bool:
    return unit in ("rad", "radian")


def parse_quantity(text: str, target: str, what: str) -> float:
    """Parse ``"5.2e-2 kg*m^2"`` (or a bare number) into SI magnitude in `target`."""
    text = str(text).strip()
    parts = text.split(None, 1)
    try:
        number = float(parts[0])
    except (ValueError, IndexError):
        raise UnitError(f"{what}: cannot read a number from {text!r}") from None
    unit = parts[1] if len(parts) > 1 else None
    return to_si(number, unit, target, what)
