"""The distillation-gap report: a retrained student's row pairs it with its source set's runs."""

from __future__ import annotations

import json
import sys

import pytest

SOURCE = "maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02"
VARIANT = f"{SOURCE}-student1000-nogan"


@pytest.fixture
def gap(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("maze2d_gap.py")
    monkeypatch.setattr(module, "OUT", tmp_path / "maze2d-gap")
    monkeypatch.setattr(module, "REPORT", tmp_path / "maze2d-gap.md")
    # The evaluations are read through maze2d.py's own reader, from its OUT.
    monkeypatch.setattr(sys.modules["maze2d"], "OUT", tmp_path / "maze2d")
    module.tmp = tmp_path
    (tmp_path / "maze2d-gap").mkdir()
    (tmp_path / "maze2d").mkdir()
    return module


def _gaps(ctm_1: float) -> dict:
    gaps = {s: {"gap": 0.05, "position_gap": 0.06} for s in ("ctm-2", "diffusion-1")}
    gaps |= {s: {"gap": 0.01, "position_gap": 0.02} for s in ("diffusion-10", "diffusion-20")}
    return gaps | {"ctm-1": {"gap": ctm_1, "position_gap": 2 * ctm_1}}


def _write(gap, run: str, ctm_1: float) -> None:
    obj = {"run": run, "env": "maze2d-umaze-v1", "starts": 100, "candidates": 8}
    obj |= {"reference": "diffusion-40", "gaps": _gaps(ctm_1), "git_commit": "abcdef123"}
    (gap.OUT / f"{run}.json").write_text(json.dumps(obj))


def _episodes(gap, run: str, evaluation: str, scores: list[float]) -> None:
    obj = {"episodes": len(scores), "episode_scores": scores, "seed": 0}
    obj["normalized_score"] = {"mean": sum(scores) / len(scores), "stderr": 1.0}
    (gap.tmp / "maze2d" / f"{run}-{evaluation}-n1.json").write_text(json.dumps(obj))


def test_the_variant_row_is_paired_with_its_source_sets_ctp_and_diffusion(gap):
    assert gap.source_set(VARIANT) == SOURCE and gap.source_set(SOURCE) == SOURCE
    _write(gap, SOURCE, 0.055)
    _write(gap, VARIANT, 0.03)
    _episodes(gap, SOURCE, "ctm-1", [100.0, 120.0, 140.0])
    _episodes(gap, SOURCE, "diffusion-20", [110.0, 130.0, 150.0])
    _episodes(gap, VARIANT, "ctm-1", [104.0, 124.0, 148.0])
    gap.write_report()
    rows = {line.split(" | ")[0][2:]: line for line in gap.REPORT.read_text().splitlines()}
    variant, source = rows[VARIANT], rows[SOURCE]
    assert "| 0.0300 / 0.060 |" in variant and "| 0.0550 / 0.110 |" in source
    # 104 - 100, 124 - 120, 148 - 140: mean 5.3, s.e. 1.3; against diffusion -4.7 ± 1.3.
    assert "| +5.3 ± 1.3 | -4.7 ± 1.3 | abcdef1 |" in variant
    assert "| - | -10.0 ± 0.0 | abcdef1 |" in source


def test_a_set_without_its_evaluation_says_not_run(gap):
    _write(gap, VARIANT, 0.03)
    gap.write_report()
    assert "| not run | not run | not run | abcdef1 |" in gap.REPORT.read_text()
