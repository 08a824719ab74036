"""The compiler: a `.tb` text in, a `CasadiModel` out, one module per stage.

    syntax     the AST of a .tb file (dataclasses with source positions)
    parser     stage 1: text -> syntax.Config                  (lark)
    library    the module library and parameter sets (YAML)
    units      values with units (pint)
    assembly   stage 2: instances, ports, joins -> Assembly    (networkx)
    lump       stage 3: rigid bodies with provenance -> Bodies
    mechanics  stage 4: modes, EOM, lambda, impact maps -> Mechanics   (sympy)
    emit       stage 5: CasADi Functions -> CasadiModel
    codegen    optional C code of the Functions

This module chains them: parse -> assemble -> lump -> derive -> emit.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from testbed.compiler.arm import ArmCompiled, check_plain, compile_arm
from testbed.compiler.assembly import assemble
from testbed.compiler.emit import emit
from testbed.compiler.library import load_library, load_parameter_set
from testbed.compiler.lump import Bodies, lump
from testbed.compiler.mechanics import Mechanics, derive
from testbed.model import CasadiModel
from testbed.compiler.parser import parse, read_source


@dataclass(frozen=True)
class Compiled:
    """Every stage's result, for inspection (`testbed compile` prints from it)."""

    bodies: Bodies
    mechanics: Mechanics
    model: CasadiModel


def build_bodies(text: str, path: str = "<string>", params: str | None = None, library: str | None = None,
                 libraries: Sequence[str | Path] = ()) -> Bodies:
    """Parse, assemble and lump (stages 1-3) a .tb source text.

    `library` replaces the shipped module library; `libraries` are a user's
    files laid over it (``--library FILE``: new or replaced module types).
    """
    lib = load_library(library, layers=tuple(libraries))
    return lump(assemble(parse(text, path), lib, load_parameter_set(params, lib)))


def compile_text(text: str, path: str = "<string>", params: str | None = None, hysteresis: bool = False,
                 library: str | None = None, libraries: Sequence[str | Path] = ()) -> CasadiModel:
    """Compile .tb source text to a `CasadiModel`.

    >>> compile_text("M-S-B-C-L").state_names
    ['theta', 'psi', 'q', 'psi_dot', 'q_dot']
    """
    return compile_full(text, path, params, hysteresis, library, libraries).model


def compile_full(text: str, path: str = "<string>", params: str | None = None, hysteresis: bool = False,
                 library: str | None = None, libraries: Sequence[str | Path] = ()) -> "Compiled | ArmCompiled":
    config = parse(text, path)
    if config.joints:  # an arm (SPEC §5): its own derivation, the single-joint stages per joint
        return compile_arm(config, params, library, hysteresis, libraries=tuple(libraries))
    check_plain(config)
    lib = load_library(library, layers=tuple(libraries))
    bodies = lump(assemble(config, lib, load_parameter_set(params, lib)))
    mech = derive(bodies, hysteresis=hysteresis)
    return Compiled(bodies, mech, emit(mech))


def compile_file(path: str | Path, params: str | None = None, hysteresis: bool = False,
                 library: str | None = None, libraries: Sequence[str | Path] = ()) -> CasadiModel:
    """Compile a .tb file (``params``: ``paper`` (default), ``calibrated`` or a YAML path;
    ``libraries``: a user's library files over the shipped one)."""
    return compile_full(read_source(path), str(path), params, hysteresis, library, libraries).model


def compile_file_full(path: str | Path, params: str | None = None, hysteresis: bool = False,
                      library: str | None = None, libraries: Sequence[str | Path] = ()) -> Compiled:
    return compile_full(read_source(path), str(path), params, hysteresis, library, libraries)
