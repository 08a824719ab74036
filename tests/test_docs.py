"""The runnable examples in every module's docstrings run (those marked +SKIP need a long solve)."""

import doctest
import importlib
import pkgutil

import pytest

import testbed

MODULES = ["testbed"] + sorted(m.name for m in pkgutil.walk_packages(testbed.__path__, "testbed.")
                               if not m.name.endswith("__main__"))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
