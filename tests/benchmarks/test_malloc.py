"""benchmarks/malloc.py: alternating pairs of timing processes, the summary and the refusals."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest


@pytest.fixture
def bench(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("malloc.py")
    monkeypatch.setattr(module, "RESULTS", tmp_path)
    return module


def test_pairs_alternate_and_the_summary_reads_them(bench, tmp_path, umaze_dataset, monkeypatch):
    from ctp.training.train import train
    from helpers import tiny_config

    run = train(tiny_config(2), umaze_dataset, tmp_path / "run", progress=False)
    argv = ["malloc.py", "--run", str(run), "--pairs", "3", "--decisions", "2", "--warmup", "0"]
    monkeypatch.setattr(sys, "argv", [*argv, "--tag", "test"])
    bench.main()
    out = json.loads((tmp_path / "malloc-test.json").read_text())
    assert [p["kept_first"] for p in out["pairs"]] == [False, True, False]
    ratios = [p["default_ms"] / p["kept_ms"] for p in out["pairs"]]
    assert all(p["default_ms"] > 0 and p["kept_ms"] > 0 for p in out["pairs"])
    assert out["ratio_default_over_kept_median"] == pytest.approx(np.median(ratios))
    assert out["kept_faster_pairs"] == sum(r > 1 for r in ratios)
    assert (out["threads"], out["decisions"], out["candidates"], out["envs"]) == (1, 2, 50, 1)
    assert out["device"].endswith("(1 threads)") and out["git_commit"] and out["command"]


def test_a_folder_without_a_run_is_refused(bench, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["malloc.py", "--run", str(tmp_path)])
    with pytest.raises(SystemExit, match="not a trained run folder"):
        bench.main()


def test_a_timing_process_that_fails_is_one_line(bench, tmp_path, monkeypatch):
    (tmp_path / "config.json").write_text("{}")  # a run folder in name only
    monkeypatch.setattr(sys, "argv", ["malloc.py", "--run", str(tmp_path), "--pairs", "1"])
    with pytest.raises(SystemExit, match="the timing process failed"):
        bench.main()
