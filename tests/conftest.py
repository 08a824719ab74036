"""Shared problem factories for the tests."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session", autouse=True)
def _model_cache(tmp_path_factory):
    """The commands' compiled-model cache (`testbed.model_cache`) in a folder of this session."""
    import os

    os.environ["TESTBED_CACHE_DIR"] = str(tmp_path_factory.mktemp("model-cache"))
    yield
CONFIGS = ROOT / "configs"
TEST_CONFIGS = Path(__file__).resolve().parent / "configs"


def study_file(folder: Path, sequences: str, name: str = "s.yaml") -> Path:
    """A study YAML (`testbed explore`) of the BSA at t_f = 0.5 s with ``sequences: BSA: <sequences>``."""
    study = folder / name
    study.write_text(f"configs:\n  BSA: {CONFIGS / 'bsa.tb'}\nexperiments:\n  - tf: [0.5]\n"
                     f"sequences:\n  BSA: {sequences}\n")
    return study


@functools.lru_cache(maxsize=None)
def compiled(text: str, params: str = "paper", hysteresis: bool = False):
    """Compile .tb text once per test session (compiling is deterministic)."""
    from testbed.compiler import compile_full

    return compile_full(text, "<test>", params=params, hysteresis=hysteresis)


@pytest.fixture
def bsa():
    return compiled("M-S-B-C-L").model
