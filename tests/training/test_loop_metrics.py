"""metrics.jsonl: one line per log_every steps, each metric's mean over the steps that returned it."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from ctp.training.loop import run_stage


class _Alternating:
    """A stage that returns generator metrics on even steps and a discriminator's on odd ones,
    as the CTM student does once its GAN term is on."""

    name = "student"
    device = torch.device("cpu")

    def __init__(self):
        self.module = nn.Linear(1, 1)

    def step(self, step: int) -> dict[str, float]:
        if step % 2:
            return {"disc_loss": float(step)}
        return {"ctm_loss": float(step), "loss": 10.0 * step}

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass

    def final_module(self) -> nn.Module:
        return self.module


def test_every_line_holds_the_mean_of_each_metric_since_the_last_line(tmp_path):
    run_stage(
        _Alternating(),
        tmp_path,
        total_steps=10,
        checkpoint_every=100,
        log_every=4,
        progress=False,
    )
    lines = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [line["step"] for line in lines] == [4, 8, 10]
    # steps 0-3: generator on 0 and 2, discriminator on 1 and 3; a line ending on an odd step
    # still carries the generator's losses
    assert lines[0]["ctm_loss"] == pytest.approx(1.0) and lines[0]["loss"] == pytest.approx(10.0)
    assert lines[0]["disc_loss"] == pytest.approx(2.0)
    assert (lines[1]["ctm_loss"], lines[1]["disc_loss"]) == pytest.approx((5.0, 6.0))
    assert (lines[2]["ctm_loss"], lines[2]["disc_loss"]) == pytest.approx((8.0, 9.0))
    assert (tmp_path / "student.safetensors").is_file()
