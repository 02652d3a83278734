"""Training writes a self-describing run folder, resumes after SIGKILL to the same weights, stops on NaN."""

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from ctp.errors import CTPError
from ctp.models import STAGES, load_run
from ctp.training.train import train
from helpers import tiny_config

SCRIPT = """
import sys, torch
torch.set_num_threads(1)
from ctp.config import RunConfig
from ctp.training.train import train
cfg = RunConfig.from_json(open(sys.argv[1]).read())
train(cfg, sys.argv[2], sys.argv[3], progress=False)
"""


def _weights(run: Path) -> dict[str, torch.Tensor]:
    out = {}
    for name in STAGES:
        for k, v in load_file(str(run / f"{name}.safetensors")).items():
            out[f"{name}/{k}"] = v
    return out


def test_run_folder_rebuilds_itself(tmp_path, umaze_dataset):
    run = train(tiny_config(6), umaze_dataset, tmp_path / "run", progress=False)
    for name in ("config.json", "normalizers.json", "metrics.jsonl"):
        assert (run / name).is_file()
    models = load_run(run)
    assert models.config == tiny_config(6)
    assert models.obs_dim == 4 and models.act_dim == 2
    assert all(getattr(models, s) is not None for s in STAGES)
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert {x["stage"] for x in lines} == set(STAGES)
    teacher = [x["seconds"] for x in lines if x["stage"] == "teacher"]
    assert teacher == sorted(teacher) and teacher[0] > 0  # wall-clock seconds of the stage so far


def test_sigkill_then_resume_reaches_the_same_weights(tmp_path, umaze_dataset):
    torch.set_num_threads(1)
    cfg_path = tmp_path / "cfg.json"
    cfg_path.write_text(tiny_config(30).to_json())
    script = tmp_path / "train.py"
    script.write_text(SCRIPT)

    def run(out: Path, kill_when: Path | None = None) -> None:
        proc = subprocess.Popen([sys.executable, str(script), str(cfg_path), umaze_dataset, out])
        if kill_when is not None:
            deadline = time.time() + 120
            while not kill_when.exists() and proc.poll() is None and time.time() < deadline:
                time.sleep(0.01)
            proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=300) in (0, -signal.SIGKILL)

    run(tmp_path / "straight")
    run(tmp_path / "killed", kill_when=tmp_path / "killed" / "state" / "student.pt")
    assert not (tmp_path / "killed" / "critic.safetensors").exists()
    run(tmp_path / "killed")
    a, b = _weights(tmp_path / "straight"), _weights(tmp_path / "killed")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_nan_loss_stops_with_message_and_keeps_last_checkpoint(
    tmp_path, umaze_dataset, monkeypatch
):
    from ctp.training import stages

    calls = {"n": 0}
    real = stages.TeacherStage.step

    def flaky(self, step):
        calls["n"] += 1
        metrics = real(self, step)
        return metrics | {"loss": float("nan")} if step == 7 else metrics

    monkeypatch.setattr(stages.TeacherStage, "step", flaky)
    with pytest.raises(CTPError, match="loss became nan at step 7"):
        train(tiny_config(30), umaze_dataset, tmp_path / "run", progress=False)
    state = torch.load(tmp_path / "run" / "state" / "teacher.pt", weights_only=False)
    assert state["step"] == 6
    assert not (tmp_path / "run" / "teacher.safetensors").exists()


def test_a_different_config_in_the_same_folder_is_refused(tmp_path, umaze_dataset):
    train(tiny_config(3), umaze_dataset, tmp_path / "run", stages=("critic",), progress=False)
    with pytest.raises(CTPError, match="different configuration"):
        train(tiny_config(4), umaze_dataset, tmp_path / "run", progress=False)


def test_a_run_resumes_on_another_device_but_not_with_other_settings():
    cfg = tiny_config(3)
    moved = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, device="cuda"))
    assert cfg.trains_as(moved) and moved.trains_as(cfg)
    reseeded = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=1))
    assert not cfg.trains_as(reseeded)


def test_inverse_dynamics_seed_redraws_that_stage_alone(tmp_path, umaze_dataset):
    """inverse_dynamics_seed changes the inverse dynamics' weights and no other stage's; unset,
    or set to the run's own seed, it trains exactly as before."""
    cfg = tiny_config(4)
    with_seed = {
        z: dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, inverse_dynamics_seed=z))
        for z in (0, 7)
    }
    assert with_seed[7].train.seed_of("inverse_dynamics") == 7
    assert with_seed[7].train.seed_of("teacher") == cfg.train.seed_of("inverse_dynamics") == 0
    runs = {"plain": train(cfg, umaze_dataset, tmp_path / "plain", progress=False)}
    for z, c in with_seed.items():
        runs[z] = train(c, umaze_dataset, tmp_path / f"seed{z}", progress=False)
    weights = {k: _weights(run) for k, run in runs.items()}
    for key, value in weights["plain"].items():
        assert torch.equal(value, weights[0][key]), key
        if not key.startswith("inverse_dynamics/"):
            assert torch.equal(value, weights[7][key]), key
    ids = [k for k in weights["plain"] if k.startswith("inverse_dynamics/")]
    assert ids and not all(torch.equal(weights["plain"][k], weights[7][k]) for k in ids)
