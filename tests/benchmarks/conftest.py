"""Loading a benchmark script as a module, the way its report tests need it."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture
def load_benchmark(monkeypatch):
    """load_benchmark("maze2d_plans.py") -> the script as a module, importing its sibling
    maze2d.py from benchmarks/; the sibling is forgotten again after the test."""

    def load(script: str):
        monkeypatch.syspath_prepend(str(BENCHMARKS))
        spec = importlib.util.spec_from_file_location(
            Path(script).stem + "_bench", BENCHMARKS / script
        )
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    yield load
    sys.modules.pop("maze2d", None)
