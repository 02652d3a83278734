"""Jump-step training windows over an offline dataset (paper eq. 1).

A window starting at transition k of an episode is the state sequence

    x_0(tau) = (s_k, s_{k+M}, ..., s_{k+(H-1)M})                  (H states, stride M)

together with a_k, s_{k+M} (the inverse-dynamics pair) and the discounted Monte-Carlo return

    R_k = sum_{h=0}^{T-1-k} gamma^h (r_{k+h} + b)                 (to the episode's end)

where b is a reward offset (0, or DV's -1 for Maze2D goal-arrival paths, where with gamma 1 it
makes R_k = -(steps to the goal)). With an absorbing end (`absorbing_end`), the episode's last
state L is taken to stay put forever, as the padded windows show it, earning its reward again at
every step past the end:

    R_k += sum_{h > L-k} gamma^h (r_L + b) = gamma^{L-k+1} (r_L + b) / (1 - gamma)   (gamma < 1)

On Maze2D's per-target episodes, which end where the ball reaches its target, this makes an
episode that ends inside the goal disc worth holding the goal, which the data's controller never
does (it draws a new target on arrival); without it a plan that sits at the goal is worth no
more than one that passes through the disc on its way elsewhere (docs/choices.md).

Indices past the episode's last row are clipped to that row, so a window that runs off the end
repeats the final state (the DiffusionVeteran padding convention). There is one window per
transition. Everything is stored flat, with the episode's last row per transition, and windows
are gathered with fancy indexing: no per-window Python loop.

Symbols: H = horizon, M = stride, gamma = discount, N = transitions in the dataset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctp.data.episodes import OfflineDataset


@dataclass(frozen=True)
class WindowBatch:
    """A batch of B windows.

    states:      (B, H, obs_dim) float32, s_{k + j M} for j = 0..H-1, clipped to the episode end.
    actions:     (B, act_dim) float32, a_k.
    next_states: (B, obs_dim) float32, s_{k+M} (clipped the same way).
    returns:     (B,) float32, R_k.
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    returns: np.ndarray


def discounted_returns(rewards: np.ndarray, episode_last: np.ndarray, gamma: float) -> np.ndarray:
    """R_k = sum_{h=0}^{last_k - k} gamma^h r_{k+h} for every row k, within its episode.

    Solves the segmented recursion R_k = r_k + g_k R_{k+1} (g_k = gamma, or 0 on an episode's
    last row) by doubling: keep A, B with R_k = A_k + B_k R_{k+s}; each round
    A_k += B_k A_{k+s}, B_k *= B_{k+s}, s *= 2. B only multiplies discounts, so nothing overflows,
    and after ceil(log2(longest episode)) rounds B is 0 everywhere and R = A. Cost O(N log T).

    Args:
        rewards: (N,) rewards, episodes laid end to end.
        episode_last: (N,) int, the flat row of the last step of each row's episode.
        gamma: the discount.

    Returns:
        (N,) float32.
    """
    N = len(rewards)
    A = np.asarray(rewards, dtype=np.float64).copy()
    B = np.where(np.arange(N) < episode_last, gamma, 0.0)
    s = 1
    while s < N and np.any(B):
        # R_k = A_k + B_k (A_{k+s} + B_{k+s} R_{k+2s}); rows past N contribute nothing.
        A[: N - s] += B[: N - s] * A[s:]
        B[: N - s] *= B[s:]
        B[N - s :] = 0.0
        s *= 2
    return A.astype(np.float32)


class JumpWindows:
    """Every jump-step window of a dataset, gathered on demand.

    Attributes:
        observations: (N, obs_dim) float32, all states laid end to end.
        actions: (N, act_dim) float32.
        returns: (N,) float32, R_k per transition.
        episode_last: (N,) int64, flat row of the last step of each transition's episode.
        horizon, stride, gamma: H, M, gamma.
        reward_offset: b, added to every reward before the returns.
        absorbing_end: add the last state's reward for ever after the end (gamma < 1).
    """

    def __init__(
        self,
        dataset: OfflineDataset,
        horizon: int,
        stride: int,
        gamma: float = 0.99,
        reward_offset: float = 0.0,
        absorbing_end: bool = False,
    ) -> None:
        if horizon < 1 or stride < 1:
            raise ValueError(f"horizon and stride must be >= 1, got {horizon} and {stride}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        if absorbing_end and gamma >= 1.0:
            raise ValueError("an absorbing end needs gamma < 1: its return would be infinite")
        self.horizon = horizon
        self.stride = stride
        self.gamma = gamma
        self.observations = dataset.concatenated("observations").astype(np.float32, copy=False)
        self.actions = dataset.concatenated("actions").astype(np.float32, copy=False)
        lengths = np.array([len(e) for e in dataset.episodes], dtype=np.int64)
        self.episode_last = np.repeat(np.cumsum(lengths) - 1, lengths)  # (N,)
        rewards = dataset.concatenated("rewards") + np.float32(reward_offset)
        self.returns = discounted_returns(rewards, self.episode_last, gamma)
        if absorbing_end:
            to_end = (self.episode_last - np.arange(len(rewards)) + 1).astype(np.float64)  # L-k+1
            tail = gamma**to_end * rewards[self.episode_last] / (1.0 - gamma)  # (N,)
            self.returns = (self.returns + tail).astype(np.float32)

    @property
    def num_windows(self) -> int:
        """One window per transition."""
        return len(self.observations)

    def indices(self, starts: np.ndarray) -> np.ndarray:
        """(B, H) flat rows k + j M of the windows starting at rows `starts` (B,), clipped."""
        starts = np.asarray(starts, dtype=np.int64)
        offsets = np.arange(self.horizon, dtype=np.int64) * self.stride  # (H,)
        rows = starts[:, None] + offsets[None, :]  # (B, H)
        return np.minimum(rows, self.episode_last[starts][:, None])

    def batch(self, starts: np.ndarray) -> WindowBatch:
        """The windows starting at flat rows `starts` (B,)."""
        starts = np.asarray(starts, dtype=np.int64)
        next_rows = np.minimum(starts + self.stride, self.episode_last[starts])  # (B,)
        return WindowBatch(
            states=self.observations[self.indices(starts)],  # (B, H, obs_dim)
            actions=self.actions[starts],
            next_states=self.observations[next_rows],
            returns=self.returns[starts],
        )

    def sample(self, rng: np.random.Generator, batch_size: int) -> WindowBatch:
        """`batch_size` windows with start rows drawn uniformly with replacement."""
        return self.batch(rng.integers(0, self.num_windows, size=batch_size))
