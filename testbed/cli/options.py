"""Argument types of the command line: counts and rates that must be in range, said by argparse
(``testbed solve: error: argument --starts: must be at least 0, got -1``, exit 2) before any
work, instead of an internal error or a silent default deep inside a command."""

from __future__ import annotations

import argparse


def count(least: int):
    """An integer of at least `least`.

    >>> count(1)("3")
    3
    """
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be at least {least}, got {value}")
        return value

    parse.__name__ = "count"  # argparse names the type in its messages
    return parse


def positive(text: str) -> float:
    """A positive finite number.

    >>> positive("0.5")
    0.5
    """
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def duration(text: str) -> float:
    """A positive time in s, with a unit as ``--tf`` of ``solve`` takes it (``500ms``, ``0.5s``, ``0.5``).

    >>> duration("500ms")
    0.5
    """
    from testbed.errors import TestbedError
    from testbed.optimal.values import parse_value

    try:
        value = parse_value(text, "", "time")
    except TestbedError:
        raise argparse.ArgumentTypeError(f"expected a time such as 1.0, 1.0s or 500ms, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


class CommaList(argparse.Action):
    """A comma-separated list that a repeated flag extends: ``--fit L.L --fit S.K`` is
    ``--fit L.L,S.K`` (the second had replaced the first, and the fit left L.L out unsaid).

    >>> p = argparse.ArgumentParser()
    >>> _ = p.add_argument("--fit", action=CommaList)
    >>> p.parse_args(["--fit", "L.L", "--fit", "S.K,S.alpha"]).fit
    'L.L,S.K,S.alpha'
    """

    def __call__(self, parser, namespace, values, option_string=None):
        before = getattr(namespace, self.dest, None)
        setattr(namespace, self.dest, values if not before else f"{before},{values}")
