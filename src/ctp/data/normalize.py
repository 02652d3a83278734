"""Per-feature normalizers over the last axis, for numpy arrays and torch tensors alike.

Both are affine, y = (x - shift) / scale:
* GaussianNormalizer: shift = mean, scale = std, so the data has zero mean and unit std.
* MinMaxNormalizer: shift = (max + min) / 2, scale = (max - min) / 2, mapping [min, max] to
  [-1, 1].
A feature with zero std or zero range gets scale 1 (it is only shifted).
"""

from __future__ import annotations

from typing import ClassVar, TypeVar

import numpy as np
import torch

from ctp.errors import CTPError

Array = TypeVar("Array", np.ndarray, torch.Tensor)


class Normalizer:
    """Affine per-feature map y = (x - shift) / scale over the last axis; see the subclasses."""

    kind: ClassVar[str]

    def __init__(self, shift: np.ndarray, scale: np.ndarray) -> None:
        self.shift = np.asarray(shift, dtype=np.float64)  # (D,)
        self.scale = np.asarray(scale, dtype=np.float64)  # (D,)

    @property
    def dim(self) -> int:
        return len(self.shift)

    def normalize(self, x: Array) -> Array:
        """(..., D) -> (..., D) normalized; same type, and for tensors the same device/dtype."""
        shift, scale = self._params_like(x)
        return (x - shift) / scale

    def unnormalize(self, x: Array) -> Array:
        """Inverse of `normalize`."""
        shift, scale = self._params_like(x)
        return x * scale + shift

    def state_dict(self) -> dict[str, list[float] | str]:
        """JSON-serializable parameters; `normalizer_from_state_dict` rebuilds the normalizer."""
        raise NotImplementedError

    def _params_like(self, x: Array) -> tuple[Array, Array]:
        if x.shape[-1] != self.dim:
            raise ValueError(f"expected last axis of size {self.dim}, got shape {tuple(x.shape)}")
        if isinstance(x, torch.Tensor):
            dtype = x.dtype if x.is_floating_point() else torch.float32
            return (
                torch.as_tensor(self.shift, dtype=dtype, device=x.device),
                torch.as_tensor(self.scale, dtype=dtype, device=x.device),
            )
        dtype = x.dtype if np.issubdtype(x.dtype, np.floating) else np.float32
        return self.shift.astype(dtype), self.scale.astype(dtype)


class GaussianNormalizer(Normalizer):
    """y = (x - mean) / std per feature."""

    kind = "gaussian"

    def __init__(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.mean = np.asarray(mean, dtype=np.float64)
        self.std = np.asarray(std, dtype=np.float64)
        super().__init__(self.mean, _guard(self.std))

    @classmethod
    def fit(cls, x: np.ndarray) -> GaussianNormalizer:
        """Mean and std of x (..., D) over all leading axes."""
        flat = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])  # (n, D)
        return cls(flat.mean(axis=0), flat.std(axis=0))

    def state_dict(self) -> dict[str, list[float] | str]:
        return {"kind": self.kind, "mean": self.mean.tolist(), "std": self.std.tolist()}


class MinMaxNormalizer(Normalizer):
    """y = 2 (x - min) / (max - min) - 1 per feature, so [min, max] -> [-1, 1]."""

    kind = "minmax"

    def __init__(self, min: np.ndarray, max: np.ndarray) -> None:
        self.min = np.asarray(min, dtype=np.float64)
        self.max = np.asarray(max, dtype=np.float64)
        super().__init__((self.max + self.min) / 2, _guard((self.max - self.min) / 2))

    @classmethod
    def fit(cls, x: np.ndarray) -> MinMaxNormalizer:
        """Min and max of x (..., D) over all leading axes."""
        flat = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])  # (n, D)
        return cls(flat.min(axis=0), flat.max(axis=0))

    def state_dict(self) -> dict[str, list[float] | str]:
        return {"kind": self.kind, "min": self.min.tolist(), "max": self.max.tolist()}


def normalizer_from_state_dict(state: dict) -> GaussianNormalizer | MinMaxNormalizer:
    """Rebuild a normalizer from `state_dict()` output."""
    kind = state.get("kind")
    if kind == GaussianNormalizer.kind:
        return GaussianNormalizer(np.array(state["mean"]), np.array(state["std"]))
    if kind == MinMaxNormalizer.kind:
        return MinMaxNormalizer(np.array(state["min"]), np.array(state["max"]))
    raise CTPError(f"unknown normalizer kind {kind!r} (expected 'gaussian' or 'minmax')")


def _guard(scale: np.ndarray) -> np.ndarray:
    """Scale 1 where a feature is constant, so normalizing never divides by zero."""
    return np.where(scale > 1e-12, scale, 1.0)
