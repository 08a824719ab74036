"""The whole pipeline in one call: text or file -> `CasadiModel`.

    parse -> assemble -> lump -> derive -> emit
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from testbed.assembly import assemble
from testbed.emit import emit
from testbed.library import load_library, load_parameter_set
from testbed.lump import Bodies, lump
from testbed.mechanics import Mechanics, derive
from testbed.model import CasadiModel
from testbed.parser import parse, read_source


@dataclass(frozen=True)
class Compiled:
    """Every stage's result, for inspection (`testbed compile` prints from it)."""

    bodies: Bodies
    mechanics: Mechanics
    model: CasadiModel


def build_bodies(text: str, path: str = "<string>", params: str | None = None, library: str | None = None) -> Bodies:
    """Parse, assemble and lump (stages 1-3) a .tb source text."""
    lib = load_library(library)
    return lump(assemble(parse(text, path), lib, load_parameter_set(params, lib)))


def compile_text(text: str, path: str = "<string>", params: str | None = None, hysteresis: bool = False,
                 library: str | None = None) -> CasadiModel:
    """Compile .tb source text to a `CasadiModel`.

    >>> compile_text("M-S-B-C-L").state_names
    ['theta', 'psi', 'q', 'psi_dot', 'q_dot']
    """
    return compile_full(text, path, params, hysteresis, library).model


def compile_full(text: str, path: str = "<string>", params: str | None = None, hysteresis: bool = False,
                 library: str | None = None) -> Compiled:
    bodies = build_bodies(text, path, params, library)
    mech = derive(bodies, hysteresis=hysteresis)
    return Compiled(bodies, mech, emit(mech))


def compile_file(path: str | Path, params: str | None = None, hysteresis: bool = False,
                 library: str | None = None) -> CasadiModel:
    """Compile a .tb file (``params``: ``paper`` (default), ``calibrated`` or a YAML path)."""
    return compile_full(read_source(path), str(path), params, hysteresis, library).model


def compile_file_full(path: str | Path, params: str | None = None, hysteresis: bool = False,
                      library: str | None = None) -> Compiled:
    return compile_full(read_source(path), str(path), params, hysteresis, library)
