"""benchmarks/threads.py: interleaved rounds of both thread counts, their medians, the refusals."""

from __future__ import annotations

import json
import statistics
import sys

import pytest
import torch

from ctp.config import preset


@pytest.fixture
def bench(load_benchmark):
    return load_benchmark("threads.py")


def test_rounds_alternate_and_the_rows_are_their_medians(bench, tmp_path, monkeypatch):
    order = []
    timed = iter([(10.0, 5.0), (20.0, 4.0), (12.0, 3.0), (8.0, 9.0), (30.0, 1.0), (11.0, 2.0)])

    def fake_time(self, steps, warmup):
        order.append(self.threads)
        return next(timed)

    monkeypatch.setattr(bench.Trial, "time", fake_time)
    out = tmp_path / "threads.json"
    argv = ["threads.py", "--preset", "tiny", "--rounds", "3", "--steps", "1", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    bench.main()
    assert order == [1, 2, 2, 1, 1, 2]
    record = json.loads(out.read_text())
    one, two = record["rows"]
    assert [r["teacher_steps_per_s"] for r in one["rounds"]] == [10.0, 8.0, 30.0]
    assert one["teacher_steps_per_s"] == statistics.median([10.0, 8.0, 30.0])
    assert two["denoiser_500_plans_ms"] == statistics.median([4.0, 3.0, 2.0])
    assert record["device"].endswith("(1 and 2 threads)") and record["git_commit"]


def test_a_real_round_runs_on_its_thread_count(bench):
    threads = torch.get_num_threads()
    try:
        trial = bench.Trial(preset("tiny", "maze2d-umaze-v1"), 2)
        rate, call_ms = trial.time(steps=1, warmup=0)
        assert torch.get_num_threads() == 2 and rate > 0 and call_ms > 0
    finally:
        torch.set_num_threads(threads)


def test_zero_rounds_are_refused(bench, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["threads.py", "--rounds", "0"])
    with pytest.raises(SystemExit, match="at least 1"):
        bench.main()
