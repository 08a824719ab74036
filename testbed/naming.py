"""One spelling of a mode sequence for machines, one for people.

* machine-readable outputs (CSV cells, JSON strings, file and key names):
  ``BRK->SEA`` (ASCII, no comma, so a CSV cell needs no quoting and ``cut`` and
  ``grep`` work; JSON lists stay lists, ``["BRK", "SEA"]``);
* text for people (tables, plot legends and titles, messages): ``BRK→SEA``.

Mode names are identifiers (``SEA``, ``B_C``), so neither separator can occur
inside one.  `parse_sequence` reads either spelling, and the CLI's
``BRK,SEA``, back into a tuple.  This module imports nothing of testbed's: every
layer may use it.
"""

from __future__ import annotations

import re
from typing import Iterable

__all__ = ["MACHINE_SEPARATOR", "HUMAN_SEPARATOR", "sequence_id", "sequence_label", "parse_sequence",
           "machine_spelling"]

MACHINE_SEPARATOR = "->"
HUMAN_SEPARATOR = "→"

_SPLIT = re.compile(r"\s*(?:->|→|,|>|\s-\s|-(?!>))\s*|\s+")


def sequence_id(sequence: Iterable[str]) -> str:
    """The machine spelling: ``BRK->SEA``.

    >>> sequence_id(("BRK", "SEA"))
    'BRK->SEA'
    """
    return MACHINE_SEPARATOR.join(sequence)


def sequence_label(sequence: Iterable[str]) -> str:
    """The spelling for people: ``BRK→SEA``.

    >>> sequence_label(["STG", "SEA"])
    'STG→SEA'
    """
    return HUMAN_SEPARATOR.join(sequence)


def machine_spelling(data):
    """`data` (JSON-like: dicts, lists, strings, numbers) with every sequence in its strings and
    keys spelled for machines, ``BRK->SEA``: the JSON outputs pass through it, so a label made for
    people on the way (a twin's ``solved_as``, a check's name) is not ``BRK→SEA`` there.

    >>> machine_spelling({"solved_as": "STG→SEA", "objectives": {"STG→SEA": 5.9}, "n": [1, "a→b"]})
    {'solved_as': 'STG->SEA', 'objectives': {'STG->SEA': 5.9}, 'n': [1, 'a->b']}
    """
    if isinstance(data, str):
        return data.replace(HUMAN_SEPARATOR, MACHINE_SEPARATOR)
    if isinstance(data, dict):
        return {machine_spelling(k) if isinstance(k, str) else k: machine_spelling(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [machine_spelling(v) for v in data]
    return data


def parse_sequence(text: str) -> tuple[str, ...]:
    """Modes from ``BRK->SEA``, ``BRK→SEA``, ``BRK,SEA`` or ``BRK-SEA`` (empty: ``()``).

    >>> parse_sequence("BRK->SEA"), parse_sequence("STG→SEA"), parse_sequence(" BRK, SEA ")
    (('BRK', 'SEA'), ('STG', 'SEA'), ('BRK', 'SEA'))
    >>> parse_sequence(sequence_id(("DEC", "B_C", "SEA")))
    ('DEC', 'B_C', 'SEA')
    """
    return tuple(part for part in _SPLIT.split(str(text).strip()) if part)


def sequence_gap(text: str) -> str | None:
    """Why `text` is not a mode sequence as written, where a separator has no mode on one of its
    sides (``,SEA``, ``BRK,,SEA``, ``BRK->``: `parse_sequence` would drop the empty name, and a
    forgotten mode would go unnoticed); None if every part names a mode, or the text is empty.

    >>> sequence_gap("BRK,SEA") is None, sequence_gap(",SEA"), sequence_gap("BRK->")
    (True, 'mode 1 of 2 is empty', 'mode 2 of 2 is empty')
    """
    parts = _SPLIT.split(str(text).strip())
    if not any(parts):
        return None
    empty = [i for i, part in enumerate(parts) if not part]
    return f"mode {empty[0] + 1} of {len(parts)} is empty" if empty else None


def plural(n: int, word: str) -> str:
    """``1 start``, ``2 starts``.

    >>> plural(1, "start"), plural(0, "run")
    ('1 start', '0 runs')
    """
    return f"{n} {word}" + ("" if n == 1 else "s")


def repeat_refusal(sequence) -> str | None:
    """Why `sequence` names a mode twice in a row (None if it does not): nothing switches
    between the two, so they are one phase (the search never enumerates such a sequence; solved,
    it was the single mode's problem on another grid, within its tolerance).

    >>> repeat_refusal(("BRK", "SEA")) is None, repeat_refusal(("SEA", "SEA"))
    (True, 'SEA twice in a row is one SEA phase (nothing switches between them); give it once')
    """
    repeat = next((a for a, b in zip(sequence, list(sequence)[1:]) if a == b), None)
    return None if repeat is None else (f"{repeat} twice in a row is one {repeat} phase (nothing switches "
                                        f"between them); give it once")
