"""The benchmark scripts, imported as modules by their tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture(scope="module")
def tiny_wam_eval() -> ModuleType:
    """benchmarks/tiny_wam_eval.py."""
    spec = importlib.util.spec_from_file_location("tiny_wam_eval", BENCHMARKS / "tiny_wam_eval.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
