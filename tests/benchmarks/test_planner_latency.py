"""benchmarks/planner_latency.py: its rows, its thread count, and its refusals."""

from __future__ import annotations

import json
import sys

import pytest
import torch

FAST = "--diffusion-steps 2 --repeats 1"  # K = 2: 2K - 1 = 3 denoiser evaluations


def _run(load_benchmark, monkeypatch, *args: str) -> None:
    script = load_benchmark("planner_latency.py")
    monkeypatch.setattr(sys, "argv", ["planner_latency.py", *args])
    script.main()


@pytest.fixture
def restore_threads():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def test_rows_ratio_and_ceiling(load_benchmark, monkeypatch, tiny_run, tmp_path, restore_threads):
    out = tmp_path / "latency.json"
    monkeypatch.delenv("CTP_THREADS", raising=False)
    args = [*f"{FAST} --envs 1 2 --candidates 3 --threads 2 --out".split(), str(out)]
    _run(load_benchmark, monkeypatch, str(tiny_run), *args)
    report = json.loads(out.read_text())
    assert report["device"].endswith("(2 threads)")
    cpu = [row for row in report["rows"] if row["device"] == "cpu"]
    assert [row["envs"] for row in cpu] == [1, 2]
    for row in cpu:
        assert row["candidates"] == 3
        assert row["ratio"] == pytest.approx(
            row["diffusion"]["median_ms"] / row["ctp"]["median_ms"]
        )
        assert row["ratio_ceiling"] == pytest.approx((3 + row["c"]) / (1 + row["c"]))


def test_threads_from_the_environment(
    load_benchmark, monkeypatch, tiny_run, tmp_path, restore_threads
):
    out = tmp_path / "latency.json"
    monkeypatch.setenv("CTP_THREADS", "2")
    args = [*f"{FAST} --envs 1 --candidates 2 --out".split(), str(out)]
    _run(load_benchmark, monkeypatch, str(tiny_run), *args)
    assert json.loads(out.read_text())["device"].endswith("(2 threads)")


@pytest.mark.parametrize(
    ("args", "env", "message"),
    [
        (["--threads", "0"], None, "threads 0 is not a positive integer"),
        ([], "two", "threads 'two' is not a positive integer"),
    ],
)
def test_bad_threads(load_benchmark, monkeypatch, tiny_run, capsys, args, env, message):
    if env is None:
        monkeypatch.delenv("CTP_THREADS", raising=False)
    else:
        monkeypatch.setenv("CTP_THREADS", env)
    with pytest.raises(SystemExit) as exit_info:
        _run(load_benchmark, monkeypatch, str(tiny_run), *args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_not_a_run_folder(load_benchmark, monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("CTP_THREADS", raising=False)
    with pytest.raises(SystemExit) as exit_info:
        _run(load_benchmark, monkeypatch, str(tmp_path / "missing"))
    assert exit_info.value.code == 2
    assert "is not a ctp run folder (no config.json)" in capsys.readouterr().err
