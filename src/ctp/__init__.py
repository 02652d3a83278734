"""Consistency Trajectory Planning (CTP) for offline model-based reinforcement learning.

`Planner.from_run(run_dir)` is the entry point for acting with a trained run; the command line
(`ctp --help`) covers data, training, evaluation and the demo.
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["Planner", "__version__"]


def __getattr__(name: str):
    # Importing torch is slow; load the planner only when it is asked for.
    if name == "Planner":
        from ctp.planning.planner import Planner

        return Planner
    raise AttributeError(f"module 'ctp' has no attribute {name!r}")
