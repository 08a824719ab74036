"""The CLI as a new user meets it: closed pipes, unreachable schedulers, flags and help."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

from testbed.cli import main

from conftest import CONFIGS


def _env():
    """The environment as given (in CI: the installed package), without the debug switch."""
    return {k: v for k, v in os.environ.items() if k != "TESTBED_DEBUG"}


# --- item 4: a closed pipe is not a bug ------------------------------------------------


@pytest.mark.parametrize("flag", ["--latex", "--json"])
def test_closed_pipe_is_not_an_internal_error(flag):
    """`testbed compile ... | head -0`: the reader is gone before testbed writes."""
    proc = subprocess.Popen([sys.executable, "-m", "testbed", "compile", str(CONFIGS / "bsa.tb"), flag],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env())
    proc.stdout.close()  # the reader closes first: every write testbed makes hits a closed pipe
    err = proc.stderr.read().decode()
    code = proc.wait(timeout=120)
    assert code in (0, 141), err
    assert "internal error" not in err and "Traceback" not in err and "Exception ignored" not in err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_names_its_address(tmp_path, capsys):
    pytest.importorskip("distributed")
    study = tmp_path / "s.yaml"
    study.write_text(f"name: s\nparams: calibrated\nconfigs: {{SEA: {CONFIGS / 'sea.tb'}}}\n"
                     "experiments: [{tf: [0.3]}]\nsequences: {SEA: [[SEA]]}\n")
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    t0 = time.perf_counter()
    code = main(["explore", str(study), "--scheduler", address, "--quiet"])
    elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"cannot reach the Dask scheduler at {address}" in err
    assert "internal error" not in err
    assert elapsed < 25  # not distributed's 30 s default
