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
