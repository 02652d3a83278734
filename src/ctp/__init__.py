"""Consistency Trajectory Planning (CTP) for offline model-based reinforcement learning."""

__version__ = "0.1.0"
