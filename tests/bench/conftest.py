"""The benchmark scripts, imported as modules by their tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def benchmark(name: str) -> ModuleType:
    """benchmarks/NAME.py, imported."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def tiny_wam_eval() -> ModuleType:
    """benchmarks/tiny_wam_eval.py."""
    return benchmark("tiny_wam_eval")


@pytest.fixture(scope="module")
def proposal_testbeds() -> ModuleType:
    """benchmarks/proposal_testbeds.py."""
    return benchmark("proposal_testbeds")
