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


@pytest.mark.parametrize("script, files", [
    ("launch.py", ["bsa_tf1.csv", "bsa_tf1.mat", "bsa_tf1.json", "bsa_tf1.png", "bsa_q0_30.png"]),
    ("identify.py", ["delay_run.csv", "hysteresis_run.csv", "fitted.yaml", "fit.png"]),
])
def test_the_example_scripts_run(script, files, tmp_path):
    """examples/launch.py had stopped with a KeyError: it asked for the hysteresis replay
    without the hysteresis model that replay needs."""
    import os
    import subprocess
    import sys

    from conftest import ROOT

    env = {k: v for k, v in os.environ.items() if k != "TESTBED_DEBUG"}
    run = subprocess.run([sys.executable, str(ROOT / "examples" / script), "--out", str(tmp_path / "out")],
                         cwd=tmp_path, capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "Traceback" not in run.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(files)
