"""What a user hits after `pip install .`: shipped files found from any directory.

These tests run the CLI in a subprocess from a temporary directory, so that the
files testbed needs (bsa.tb, sea.tb, the library, the parameter sets) must come
from whatever `import testbed` resolves to there (in CI: the installed package
in site-packages, not the checkout).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import CONFIGS, ROOT


def _run(args, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "TESTBED_DEBUG"}
    return subprocess.run([sys.executable, "-m", "testbed", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def _where_testbed(cwd: Path) -> Path:
    out = subprocess.run([sys.executable, "-c", "import testbed; print(testbed.__file__)"], cwd=cwd,
                         capture_output=True, text=True, check=True).stdout
    return Path(out.strip()).parent


def test_misspelt_parameter_set_lists_the_shipped_sets(tmp_path):
    res = _run(["compile", str(CONFIGS / "bsa.tb"), "--params", "calibratd"], tmp_path)
    assert res.returncode == 2, res.stderr
    assert "unknown parameter set 'calibratd'" in res.stderr
    assert "did you mean 'calibrated'?" in res.stderr
    listed = res.stderr.split("available:")[1].strip().split(", ")
    assert {"paper", "calibrated"} <= set(listed)
    assert "Traceback" not in res.stderr


def test_missing_parameter_file_is_called_missing(tmp_path):
    res = _run(["compile", str(CONFIGS / "bsa.tb"), "--params", "nofile.yaml"], tmp_path)
    assert res.returncode == 2
    assert "'nofile.yaml': no such file" in res.stderr
    assert "unknown parameter set" not in res.stderr


def test_own_parameter_file_relative_to_the_working_directory(tmp_path):
    (tmp_path / "mine.yaml").write_text("name: mine\nmodules: {Link: {L: 0.1 kg*m^2}}\n")
    res = _run(["compile", str(CONFIGS / "bsa.tb"), "--params", "mine.yaml", "--json"], tmp_path)
    assert res.returncode == 0, res.stderr
    params = {p["name"]: p["value"] for p in json.loads(res.stdout)["parameters"]}
    assert params["L.L"] == pytest.approx(0.1)


def test_shipped_files_come_from_the_imported_package(tmp_path):
    """The default configuration lives beside the package `import testbed` finds."""
    pkg = _where_testbed(tmp_path)
    code = ("from testbed.studies.paper import DEFAULT_CONFIG; from testbed.compiler.library import "
            "default_library_path, available_parameter_sets as a; print(DEFAULT_CONFIG); "
            "print(default_library_path()); print(','.join(a()))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         check=True).stdout.split()
    config, library, sets = Path(out[0]), Path(out[1]), out[2].split(",")
    assert config.is_file() and library.is_file()
    assert {"paper", "calibrated"} <= set(sets)
    # from the installed package: inside it; from an editable checkout: the checkout's configs/
    assert pkg in config.parents or pkg.parent in config.parents


@pytest.mark.slow
@pytest.mark.ci
def test_reproduce_runs_outside_the_checkout(tmp_path):
    """`testbed reproduce` (one t_f and one q0) from a directory that has no configs/."""
    assert not (tmp_path / "configs").exists()
    res = _run(["reproduce", "--params", "calibrated", "--tf", "1.0", "--q0", "30deg", "-o", "figs", "--json"],
               tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    rep = json.loads(res.stdout)
    assert all(rep["checks"].values()), rep["checks"]
    names = {row["quantity"] for row in rep["table"]}
    assert {"tf=1 BSA [rad/s]", "q0=30deg BSA [rad/s]", "tf=1 M-S-L (sea.tb) [rad/s]"} <= names
    assert rep["tf"]["BSA"]["values"] == [1.0] and rep["q0_deg"]["BSA"]["values"] == pytest.approx([30.0])
    for name in ("exp1_stat.png", "exp2_stat.png", "energy.png", "reproduce.json"):
        assert (tmp_path / "figs" / name).stat().st_size > 0
    if "site-packages" in str(_where_testbed(tmp_path)):  # CI: the installed package, not this checkout
        assert str(ROOT) not in res.stdout + res.stderr
