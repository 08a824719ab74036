"""Units: values written with units (``15 N*m/rad``) become SI magnitudes, checked by pint.

Angles are required where the unit has one: pint counts radians as dimensionless,
so it would take ``15 N*m`` (a torque) for a stiffness in N*m/rad, or ``1.5 1/s``
for a velocity in rad/s.  testbed does not: the power of the angle (rad, deg,
rev, rpm, ...) in the value's unit must equal the target's.  A bare number is
still taken as SI where the target is dimensionless or an angle (``0.3`` for
0.3 rad).  ``Nm`` (pint: a number-metre) is refused with "did you mean N*m?".
"""

from __future__ import annotations

import functools
import math
import re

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
    if _NM.search(unit):  # pint reads "Nm" as a number-metre, never what a user means
        fixed = _NM.sub("N*m", unit)
        if "rad" in target and "rad" not in fixed and "deg" not in fixed:
            fixed += "/rad"
        raise UnitError(f"{what} = {number:g} {unit}: 'Nm' is not newton-metre; did you mean "
                        f"{number:g} {fixed}?", pos, source)
    try:
        want = ureg.Quantity(1, target or "dimensionless").dimensionality
    except Exception as exc:  # the target comes from the library: its unit string is the defect
        raise LibraryError(f"the library gives {what} the unit {target!r}, which cannot be read: {exc}") from None
    try:
        quantity = ureg.Quantity(number, unit)
    except Exception as exc:  # pint raises several unrelated classes for bad units
        raise UnitError(f"cannot read unit {unit!r} of {what}: {exc}", pos, source) from None
    plain = target in ("", "dimensionless")
    try:
        value = float(quantity.to(target or "dimensionless").magnitude)
    except Exception:
        needs = f"a plain number (dimensionless), e.g. `{number:g}`" if plain else f"{want} (e.g. {target})"
        raise UnitError(
            f"{what} = {number:g} {unit} has dimension {quantity.dimensionality}, "
            f"but {what} needs {needs}",
            pos,
            source,
        ) from None
    given, wanted = _angle_power(quantity.units), _angle_power(ureg.Unit(target or "dimensionless"))
    if given != wanted:
        # pint counts radians as dimensionless, so N*m would pass for N*m/rad: testbed does not
        if plain:  # `gear = 108 rad`: the fix is the bare number, not `108 dimensionless`
            raise UnitError(f"{what} = {number:g} {unit} has an angle, but {what} is a plain number "
                            f"(dimensionless): did you mean `{number:g}`?", pos, source)
        what_is = f"lacks the angle of {target}" if abs(given) < abs(wanted) else f"has an angle that {target} has not"
        raise UnitError(
            f"{what} = {number:g} {unit} {what_is} (radians are not implied): "
            f"did you mean `{number:g} {target}`?",
            pos,
            source,
        )
    return value


_NM = re.compile(r"(?<![A-Za-z_])Nm(?![A-Za-z_])")


def _angle_power(unit) -> float:
    """The power of the angle in a pint unit: 1 for rad/s and rpm, -1 for N*m/rad, 0 for N*m."""
    ureg = registry()
    power = 0.0
    for name, exponent in unit._units.items():
        root = ureg.get_root_units(name)[1]
        power += exponent * dict(root._units).get("radian", 0)
    return power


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
