"""The runnable examples in the docstrings run (those marked +SKIP need a long solve)."""

import doctest
import importlib

import pytest

MODULES = ["testbed", "testbed.parser", "testbed.assembly", "testbed.lump", "testbed.mechanics", "testbed.emit",
           "testbed.compiler", "testbed.errors", "testbed.units", "testbed.search", "testbed.ocp", "testbed.cli_ocp"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
