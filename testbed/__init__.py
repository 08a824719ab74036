"""testbed: a configuration language and compiler for reconfigurable elastic-actuator testbeds.

    >>> import testbed
    >>> model = testbed.compile_text("M-S-B-C-L")
    >>> model.mode_names
    ['DEC', 'SEA', 'STG', 'BRK']
"""

from testbed.compiler import compile_file, compile_text
from testbed.errors import TestbedError
from testbed.model import CasadiModel

__all__ = ["compile_file", "compile_text", "CasadiModel", "TestbedError"]
__version__ = "0.1.0"
