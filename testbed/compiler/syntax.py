"""Syntax tree of a .tb file: plain frozen dataclasses, each node with its position."""

from __future__ import annotations

from dataclasses import dataclass, field

from testbed.errors import SourcePosition


@dataclass(frozen=True)
class Name:
    text: str
    pos: SourcePosition


@dataclass(frozen=True)
class Quantity:
    """A number with an optional unit string, as written (``15 N*m/rad``)."""

    number: float
    unit: str | None
    pos: SourcePosition


@dataclass(frozen=True)
class Word:
    """A bare word value (``rigid``, ``torque``)."""

    text: str
    pos: SourcePosition


@dataclass(frozen=True)
class Assign:
    name: Name
    value: Quantity | Word
    pos: SourcePosition


@dataclass(frozen=True)
class Join:
    """A ``-`` (all matching letters) or ``-b-`` (only the b ports) between two elements."""

    letter: str | None
    pos: SourcePosition


@dataclass(frozen=True)
class Chain:
    elements: tuple[Name, ...]
    joins: tuple[Join, ...]
    pos: SourcePosition


@dataclass(frozen=True)
class InstanceDecl:
    """``name: Type(arg = value, ...)`` — arguments are variants or parameter overrides."""

    name: Name
    type: Name
    arguments: tuple[Assign, ...]
    pos: SourcePosition


@dataclass(frozen=True)
class PortRef:
    instance: Name
    port: Name
    pos: SourcePosition


@dataclass(frozen=True)
class Wire:
    """``connect X.b -> Y.b``: the m port of X to the f port of Y."""

    source: PortRef
    target: PortRef
    pos: SourcePosition


@dataclass(frozen=True)
class ModeDecl:
    """``mode BRK = B + C`` (``none`` for no engaged switch)."""

    name: Name
    switches: tuple[Name, ...]
    pos: SourcePosition


@dataclass(frozen=True)
class JointDecl:
    """``joint elbow: M-S-B-C-L on shoulder``: one joint of an arm, a module chain whose
    housing sits on the link output of `mount` (None: on the frame)."""

    name: Name
    chain: Chain
    mount: Name | None
    pos: SourcePosition


@dataclass(frozen=True)
class Config:
    path: str
    source: str
    chains: tuple[Chain, ...] = ()
    instances: tuple[InstanceDecl, ...] = ()
    wires: tuple[Wire, ...] = ()
    modes: tuple[ModeDecl, ...] = ()
    options: tuple[Assign, ...] = field(default=())
    joints: tuple[JointDecl, ...] = ()
