"""Evaluation: seeded closed-loop rollouts, score summaries, result tables, plots and latency."""

from ctp.eval.latency import component_costs, measure_latency, race_latencies
from ctp.eval.metrics import mean_stderr, results_dict, stderr, task_score
from ctp.eval.plots import plot_maze2d
from ctp.eval.report import format_results_table
from ctp.eval.rollout import EvalRun, PlanSnapshot, Recording, evaluate

__all__ = [
    "EvalRun",
    "PlanSnapshot",
    "Recording",
    "component_costs",
    "evaluate",
    "format_results_table",
    "mean_stderr",
    "measure_latency",
    "plot_maze2d",
    "race_latencies",
    "results_dict",
    "stderr",
    "task_score",
]
