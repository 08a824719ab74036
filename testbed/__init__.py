"""testbed: a configuration language and compiler for reconfigurable elastic-actuator testbeds.

    >>> import testbed
    >>> model = testbed.compile_text("M-S-B-C-L")
    >>> model.mode_names
    ['DEC', 'SEA', 'STG', 'BRK']

The package, by role (imports point down this list; `lint-imports` checks it):

    cli/        the command line
    studies/    sweeps, the paper's experiments (`reproduce`), design-space studies
    sequences/  which mode sequence is best (enumeration, relaxation)
    report/     CSV / MAT / JSON files and figures of a solution
    optimal/    problem statement, transcription, globalization, simulation, audit
    compiler/   .tb text -> CasadiModel: parse, assemble, lump, derive, emit
    model.py    the contract between compiler and optimizer (`CasadiModel`, `load_model`)
    errors.py   one exception root with file:line:col diagnostics
"""

import os as _os
import sys as _sys

from testbed.errors import TestbedError

try:
    from testbed.model import CasadiModel, load_model  # casadi, numpy: the slow part of starting
except KeyboardInterrupt:
    # Ctrl-C while the ``testbed`` command (or ``python -m testbed``) is still loading: said,
    # as `testbed.cli.main` says it later, and exit 130, not a traceback; a program that imports
    # testbed gets its KeyboardInterrupt as usual
    if _sys.argv and (_sys.argv[0] == "-m" or _os.path.basename(_sys.argv[0]) == "testbed"):
        print("interrupted", file=_sys.stderr)
        raise SystemExit(130) from None
    raise

__all__ = ["compile_file", "compile_text", "load_model", "CasadiModel", "TestbedError"]
__version__ = "0.1.0"


def __getattr__(name: str):
    # The compiler (lark, sympy) is imported on first use, so that loading a
    # saved model (`load_model`, what worker processes do) never pays for it.
    if name in ("compile_file", "compile_text"):
        from testbed import compiler

        return getattr(compiler, name)
    raise AttributeError(f"module 'testbed' has no attribute {name!r}")
