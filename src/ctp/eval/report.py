"""Plain-text tables of evaluation results (the dicts of `ctp.eval.metrics.results_dict`)."""

from __future__ import annotations

from typing import Any

_HEADER = (
    "env",
    "sampler",
    "steps",
    "NFE",
    "N",
    "episodes",
    "score (mean ± s.e.)",
    "return",
    "success",
    "latency ms (median / p90)",
)
_LEFT = {0, 1}  # text columns; the others are numbers, right-aligned


def _row(r: dict[str, Any]) -> tuple[str, ...]:
    score, ret, lat = r["normalized_score"], r["return"], r["latency_ms"]
    success = r.get("success_rate")
    return (
        str(r["env"]),
        str(r["sampler"]),
        str(r["steps"]),
        str(r["nfe_per_decision"]),
        str(r["candidates"]),
        str(r["episodes"]),
        f"{score['mean']:.1f} ± {score['stderr']:.1f}",
        f"{ret['mean']:.1f} ± {ret['stderr']:.1f}",
        "-" if success is None else f"{100 * success:.0f}%",
        f"{lat['median']:.1f} / {lat['p90']:.1f}",
    )


def format_results_table(results: list[dict[str, Any]]) -> str:
    """One aligned line per result under a header line and a rule; no trailing newline."""
    rows = [_HEADER, *(_row(r) for r in results)]
    widths = [max(len(row[c]) for row in rows) for c in range(len(_HEADER))]

    def line(row: tuple[str, ...]) -> str:
        cells = (
            cell.ljust(w) if c in _LEFT else cell.rjust(w)
            for c, (cell, w) in enumerate(zip(row, widths, strict=True))
        )
        return "  ".join(cells).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(_HEADER), rule, *(line(row) for row in rows[1:])])
