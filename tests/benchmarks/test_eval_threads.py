"""benchmarks/eval_threads.py: alternating pairs of evaluation processes, the summary, the refusals."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest


@pytest.fixture
def bench(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("eval_threads.py")
    monkeypatch.setattr(module, "RESULTS", tmp_path)
    return module


def test_pairs_alternate_and_the_summary_reads_the_runs(
    bench, tmp_path, umaze_dataset, monkeypatch
):
    from ctp.training.train import train
    from helpers import tiny_config

    run = train(tiny_config(2), umaze_dataset, tmp_path / "run", progress=False)
    argv = ["eval_threads.py", "--run", str(run), "--episodes", "1", "--envs", "1"]
    monkeypatch.setattr(sys, "argv", [*argv, "--pairs", "2", "--tag", "test"])
    bench.main()
    out = json.loads((tmp_path / "eval-threads-test.json").read_text())
    assert [p["first_threads"] for p in out["pairs"]] == [1, 2]
    ratios = [p["wall_s"]["1"] / p["wall_s"]["2"] for p in out["pairs"]]
    assert all(min(p["wall_s"].values()) > 0 for p in out["pairs"])
    assert all(p["latency_ms"]["1"]["median"] > 0 for p in out["pairs"])
    assert out["ratio_one_over_two_threads_median"] == pytest.approx(np.median(ratios))
    assert out["two_threads_faster_pairs"] == sum(r > 1 for r in ratios)
    same = [p["same_episode_scores"] for p in out["pairs"]]
    assert out["same_episode_scores_pairs"] == sum(same)
    assert (out["episodes"], out["envs"], out["sampler"], out["steps"]) == (1, 1, "ctm", 1)
    assert out["device"].endswith("(1 and 2 threads)") and out["git_commit"] and out["command"]
    assert not list(tmp_path.glob("pair*.json"))  # the runs' files lived in a temporary folder


def test_a_folder_without_a_run_is_refused(bench, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["eval_threads.py", "--run", str(tmp_path)])
    with pytest.raises(SystemExit, match="not a trained run folder"):
        bench.main()


def test_a_failed_evaluation_names_its_thread_count(bench, tmp_path, monkeypatch):
    (tmp_path / "config.json").write_text("{}")
    monkeypatch.setattr(sys, "argv", ["eval_threads.py", "--run", str(tmp_path), "--pairs", "1"])
    with pytest.raises(SystemExit, match=r"the evaluation on 1 thread\(s\) failed: "):
        bench.main()
