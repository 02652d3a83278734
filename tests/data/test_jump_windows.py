from __future__ import annotations

import numpy as np
import pytest

from ctp.data.episodes import Episode, OfflineDataset
from ctp.data.windows import JumpWindows, WindowBatch, discounted_returns


def _dataset(
    lengths: list[int], seed: int = 0, obs_dim: int = 3, act_dim: int = 2
) -> OfflineDataset:
    rng = np.random.default_rng(seed)
    episodes = [
        Episode(
            observations=rng.normal(size=(T, obs_dim)).astype(np.float32),
            actions=rng.normal(size=(T, act_dim)).astype(np.float32),
            rewards=rng.normal(size=T).astype(np.float32),
            terminals=np.eye(T, dtype=bool)[-1],
            timeouts=np.zeros(T, dtype=bool),
        )
        for T in lengths
    ]
    return OfflineDataset(episodes, format="ctp")


def _reference(dataset: OfflineDataset, H: int, M: int, gamma: float) -> WindowBatch:
    """Every window by plain loops over episodes, starts and horizon steps."""
    states, actions, next_states, returns = [], [], [], []
    for episode in dataset.episodes:
        T = len(episode)
        for k in range(T):
            states.append([episode.observations[min(k + j * M, T - 1)] for j in range(H)])
            actions.append(episode.actions[k])
            next_states.append(episode.observations[min(k + M, T - 1)])
            R = 0.0
            for h in range(T - k):
                R += gamma**h * float(episode.rewards[k + h])
            returns.append(R)
    return WindowBatch(
        np.array(states), np.array(actions), np.array(next_states), np.array(returns)
    )


@pytest.mark.parametrize(("H", "M"), [(1, 1), (4, 1), (5, 3), (8, 15)])
def test_windows_match_loop_reference(H, M):
    # Lengths include 1 and episodes shorter than H * M, so padding past the end is exercised.
    dataset = _dataset([1, 7, 2, 40, 13, 3])
    windows = JumpWindows(dataset, horizon=H, stride=M, gamma=0.9)
    reference = _reference(dataset, H, M, 0.9)
    assert windows.num_windows == dataset.num_transitions == 66
    got = windows.batch(np.arange(windows.num_windows))
    assert got.states.shape == (66, H, 3) and got.states.dtype == np.float32
    assert got.actions.shape == (66, 2) and got.next_states.shape == (66, 3)
    assert got.returns.shape == (66,) and got.returns.dtype == np.float32
    np.testing.assert_array_equal(got.states, reference.states)
    np.testing.assert_array_equal(got.actions, reference.actions)
    np.testing.assert_array_equal(got.next_states, reference.next_states)
    np.testing.assert_allclose(got.returns, reference.returns, rtol=1e-5, atol=1e-5)


def test_indices_clip_to_episode_end():
    windows = JumpWindows(_dataset([3, 10]), horizon=4, stride=2)
    # Row 1 is step 1 of episode 0 (rows 0..2); row 4 is step 1 of episode 1 (rows 3..12).
    np.testing.assert_array_equal(
        windows.indices(np.array([1, 4, 12])), [[1, 2, 2, 2], [4, 6, 8, 10], [12, 12, 12, 12]]
    )
    np.testing.assert_array_equal(windows.episode_last[[0, 2, 3, 12]], [2, 2, 12, 12])


def test_sample_draws_uniform_starts():
    dataset = _dataset([5, 9, 30])
    windows = JumpWindows(dataset, horizon=3, stride=2)
    batch = windows.sample(np.random.default_rng(7), 4096)
    starts = np.random.default_rng(7).integers(0, windows.num_windows, size=4096)
    expected = windows.batch(starts)
    np.testing.assert_array_equal(batch.states, expected.states)
    np.testing.assert_array_equal(batch.returns, expected.returns)
    counts = np.bincount(starts, minlength=windows.num_windows)
    assert counts.min() > 0  # every transition is a window start


def test_discounted_returns_long_episodes_match_loop():
    rng = np.random.default_rng(3)
    lengths = [5000, 1, 2, 777]
    rewards = rng.normal(size=sum(lengths))
    last = np.repeat(np.cumsum(lengths) - 1, lengths)
    got = discounted_returns(rewards, last, gamma=0.999)
    expected = np.empty_like(rewards)
    for i in reversed(range(len(rewards))):
        tail = expected[i + 1] if i < last[i] else 0.0
        expected[i] = rewards[i] + 0.999 * tail
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-4)
    # gamma = 1 is the plain sum to the episode end; gamma = 0 is the reward itself.
    np.testing.assert_allclose(
        discounted_returns(rewards, last, 1.0)[5001], rewards[5001:5003].sum(), rtol=1e-6
    )
    np.testing.assert_array_equal(
        discounted_returns(rewards, last, 0.0), rewards.astype(np.float32)
    )


def test_rejects_bad_settings():
    with pytest.raises(ValueError, match="horizon"):
        JumpWindows(_dataset([3]), horizon=0, stride=1)
    with pytest.raises(ValueError, match="gamma"):
        JumpWindows(_dataset([3]), horizon=2, stride=1, gamma=1.5)
    with pytest.raises(ValueError, match="absorbing"):
        JumpWindows(_dataset([3]), horizon=2, stride=1, gamma=1.0, absorbing_end=True)


@pytest.mark.parametrize("gamma", [0.5, 0.9, 0.99])
def test_absorbing_end_is_the_long_padded_sum(gamma):
    # The closed form gamma^{L-k+1} r_L / (1 - gamma) against the same episodes padded with
    # their last row's reward for many steps (gamma^pad is below float32's resolution).
    dataset = _dataset([1, 7, 2, 13], seed=3)
    windows = JumpWindows(dataset, horizon=3, stride=2, gamma=gamma, absorbing_end=True)
    pad = int(np.ceil(np.log(1e-12) / np.log(gamma)))
    want = []
    for episode in dataset.episodes:
        rewards = np.concatenate([episode.rewards, np.full(pad, episode.rewards[-1])])
        for k in range(len(episode)):
            want.append(sum(gamma**h * float(r) for h, r in enumerate(rewards[k:])))
    np.testing.assert_allclose(windows.returns, want, rtol=1e-5, atol=1e-4)
    plain = JumpWindows(dataset, horizon=3, stride=2, gamma=gamma)
    last = dataset.episodes[0].rewards[-1]  # a one-step episode: R = r + gamma r / (1 - gamma)
    assert windows.returns[0] == pytest.approx(last / (1 - gamma), rel=1e-5)
    assert plain.returns[0] == pytest.approx(last, rel=1e-6)


def test_absorbing_end_keeps_zero_final_rewards():
    # An episode that ends outside the goal (last reward 0) earns nothing after its end.
    dataset = _dataset([6, 4], seed=1)
    for episode in dataset.episodes:
        episode.rewards[-1] = 0.0
    plain = JumpWindows(dataset, horizon=2, stride=1, gamma=0.9)
    absorbing = JumpWindows(dataset, horizon=2, stride=1, gamma=0.9, absorbing_end=True)
    np.testing.assert_array_equal(absorbing.returns, plain.returns)
