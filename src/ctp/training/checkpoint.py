"""Run folders: config, normalizers, final weights (safetensors) and resumable training state.

Layout of RUN_DIR:
  config.json                 the resolved RunConfig
  normalizers.json            state, action and return normalisation statistics
  metrics.jsonl               one JSON object per log_every steps (metric means)
  teacher.safetensors         EMA teacher D_phi            (written when its stage finishes)
  student.safetensors         CTM student (the EMA target)  "
  inverse_dynamics.safetensors, critic.safetensors           "
  state/<stage>.pt            optimizer, EMA, step and RNG state, replaced atomically
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn


def _atomic(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_weights(path: Path, module: nn.Module) -> None:
    """Write a module's state dict as safetensors, atomically."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    _atomic(path, lambda tmp: save_file(tensors, tmp))


def load_weights(path: Path, module: nn.Module) -> None:
    """Load safetensors weights into `module` (strict)."""
    module.load_state_dict(load_file(str(path)))


def save_state(path: Path, state: dict) -> None:
    """Write a training-state dict with torch.save, atomically."""
    _atomic(path, lambda tmp: torch.save(state, tmp))


def load_state(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=False)


def write_json(path: Path, obj) -> None:
    text = json.dumps(obj, indent=2, sort_keys=True)
    _atomic(path, lambda tmp: Path(tmp).write_text(text))
