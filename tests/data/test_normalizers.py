from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ctp.data.normalize import GaussianNormalizer, MinMaxNormalizer, normalizer_from_state_dict
from ctp.errors import CTPError


def _data() -> np.ndarray:
    rng = np.random.default_rng(0)
    x = rng.normal(loc=[1.0, -3.0, 5.0, 0.0], scale=[2.0, 0.1, 10.0, 1.0], size=(50, 7, 4))
    x[..., 3] = 2.5  # a constant feature: std and range are 0
    return x.astype(np.float32)


@pytest.mark.parametrize("cls", [GaussianNormalizer, MinMaxNormalizer])
def test_round_trip_numpy_and_torch(cls):
    x = _data()
    normalizer = cls.fit(x)
    y = normalizer.normalize(x)
    assert isinstance(y, np.ndarray) and y.dtype == np.float32 and y.shape == x.shape
    assert np.all(np.isfinite(y))
    np.testing.assert_allclose(normalizer.unnormalize(y), x, rtol=1e-5, atol=1e-5)

    t = torch.from_numpy(x).double()
    yt = normalizer.normalize(t)
    assert isinstance(yt, torch.Tensor) and yt.dtype == torch.float64 and yt.device == t.device
    np.testing.assert_allclose(yt.numpy(), y, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(normalizer.unnormalize(yt).numpy(), x, rtol=1e-6, atol=1e-6)
    assert normalizer.normalize(torch.from_numpy(x)).dtype == torch.float32


def test_gaussian_moments():
    x = _data()
    y = GaussianNormalizer.fit(x).normalize(x).reshape(-1, 4).astype(np.float64)
    np.testing.assert_allclose(y[:, :3].mean(axis=0), 0.0, atol=1e-5)
    np.testing.assert_allclose(y[:, :3].std(axis=0), 1.0, atol=1e-5)
    np.testing.assert_allclose(y[:, 3], 0.0)  # constant feature: shifted, scale 1


def test_minmax_range():
    x = _data()
    y = MinMaxNormalizer.fit(x).normalize(x).reshape(-1, 4)
    np.testing.assert_allclose(y[:, :3].min(axis=0), -1.0, atol=1e-6)
    np.testing.assert_allclose(y[:, :3].max(axis=0), 1.0, atol=1e-6)
    np.testing.assert_allclose(y[:, 3], 0.0)


@pytest.mark.parametrize("cls", [GaussianNormalizer, MinMaxNormalizer])
def test_state_dict_round_trip(cls):
    x = _data()
    normalizer = cls.fit(x)
    state = json.loads(json.dumps(normalizer.state_dict()))
    assert state["kind"] == cls.kind
    rebuilt = normalizer_from_state_dict(state)
    assert type(rebuilt) is cls
    np.testing.assert_array_equal(rebuilt.normalize(x), normalizer.normalize(x))


def test_errors():
    normalizer = GaussianNormalizer.fit(_data())
    with pytest.raises(ValueError, match="last axis of size 4"):
        normalizer.normalize(np.zeros((3, 5)))
    with pytest.raises(CTPError, match="'quantile'"):
        normalizer_from_state_dict({"kind": "quantile"})
