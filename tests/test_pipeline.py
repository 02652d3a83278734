"""End to end on the tiny preset: data -> four models -> both samplers evaluated -> files present."""

import json

import numpy as np
import torch

from ctp.cli import main
from ctp.config import preset
from ctp.eval.workflow import evaluate_run
from ctp.planning.planner import Planner
from ctp.training.train import train

REQUIRED = (
    "env",
    "sampler",
    "steps",
    "candidates",
    "episodes",
    "nfe_per_decision",
    "normalized_score",
    "return",
    "latency_ms",
    "git_commit",
    "device",
    "date",
    "command",
)


def test_tiny_pipeline_trains_and_evaluates_both_samplers(tmp_path, umaze_dataset, monkeypatch):
    run = train(preset("tiny", "maze2d-umaze-v1"), umaze_dataset, tmp_path / "run", progress=False)
    for name in ("teacher", "student", "inverse_dynamics", "critic"):
        assert (run / f"{name}.safetensors").is_file()
    for sampler, steps, nfe in (("ctm", 1, 1), ("diffusion", 3, 5)):
        results, out, png = evaluate_run(
            run,
            episodes=2,
            sampler=sampler,
            steps=steps,
            num_envs=2,
            device="cpu",
            progress=False,
        )
        assert out.is_file() and json.loads(out.read_text()) == results
        assert png is not None and png.stat().st_size > 0
        for key in REQUIRED:
            assert key in results, key
        assert results["nfe_per_decision"] == nfe
        assert results["training_paths"] == "episodes"
        assert np.isfinite(results["normalized_score"]["mean"])
        assert np.isfinite(results["return"]["mean"])
        assert results["latency_ms"]["median"] > 0
        assert results["precision"] == "fp32"  # the CPU plans in fp32 unless asked
    out = tmp_path / "bf16.json"
    args = ["evaluate", str(run), "--episodes", "1", "--envs", "1", "--precision", "bf16"]
    main([*args, "--device", "cpu", "--out", str(out), "--no-plot", "--no-progress"])
    bf16 = json.loads(out.read_text())
    assert bf16["precision"] == "bf16" and np.isfinite(bf16["normalized_score"]["mean"])
    # --compile: the same episodes as the plain path ("aot_eager" traces without generating
    # code, so the arithmetic, and with it every action, is the plain path's).
    real = torch.compile
    monkeypatch.setattr(torch, "compile", lambda m, **kw: real(m, backend="aot_eager", **kw))
    runs = {}
    for flag in ([], ["--compile"]):
        out = tmp_path / f"compile{len(flag)}.json"
        args = ["evaluate", str(run), "--episodes", "2", "--envs", "2", "--device", "cpu"]
        main([*args, *flag, "--out", str(out), "--no-plot", "--no-progress"])
        runs[bool(flag)] = json.loads(out.read_text())
    torch._dynamo.reset()
    assert runs[True]["compiled"] and not runs[False]["compiled"]
    assert runs[True]["episode_scores"] == runs[False]["episode_scores"]
    assert runs[True]["return"] == runs[False]["return"]


def test_candidates_start_at_the_observation_and_selection_is_the_critic_argmax(
    tmp_path, umaze_dataset
):
    run = train(preset("tiny", "maze2d-umaze-v1"), umaze_dataset, tmp_path / "run", progress=False)
    obs = np.array([[1.0, 1.0, 0.1, -0.2], [3.0, 2.5, 0.0, 0.0], [2.1, 3.0, 1.0, 1.0]], np.float32)
    for sampler in ("ctm", "diffusion"):
        planner = Planner.from_run(run, device="cpu", sampler=sampler, candidates=7)
        result = planner.plan(obs)
        s = torch.as_tensor(planner.models.normalizers.states.normalize(obs))
        assert result.candidates.shape == (3, 7, 32, 4)
        torch.testing.assert_close(result.candidates[:, :, 0], s[:, None].expand(3, 7, 4))
        np.testing.assert_allclose(result.plans[:, 0], obs, rtol=1e-5, atol=1e-5)
        values = planner.models.critic(result.candidates.reshape(21, 32, 4)).view(3, 7)
        assert torch.equal(result.best, values.argmax(dim=1))
        assert result.actions.shape == (3, 2)
        single = planner.act(obs[0])
        assert single.shape == (2,)
