"""Shared problem factories for the tests."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
TEST_CONFIGS = Path(__file__).resolve().parent / "configs"


@functools.lru_cache(maxsize=None)
def compiled(text: str, params: str = "paper", hysteresis: bool = False):
    """Compile .tb text once per test session (compiling is deterministic)."""
    from testbed.compiler import compile_full

    return compile_full(text, "<test>", params=params, hysteresis=hysteresis)


@pytest.fixture
def bsa():
    return compiled("M-S-B-C-L").model
