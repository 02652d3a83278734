"""Summary facts about a dataset file, for `ctp data info`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctp.data.loading import load_dataset, nonfinite_counts


def dataset_info(path: str | Path, *, max_episode_steps: int | None = None) -> dict:
    """Facts about the dataset at `path`; NaN/inf values are counted, not raised.

    Returns a JSON-able dict with: format, path, env_id, episodes, transitions, obs_dim, act_dim,
    reward_min/max/mean, episode_length_min/mean/max, terminals, timeouts (counts of set flags),
    nonfinite (key -> count of NaN/inf entries, keys with none left out), extras (extra keys),
    and the reference scores when the file gives them.
    """
    dataset = load_dataset(path, max_episode_steps=max_episode_steps, allow_nonfinite=True)
    rewards = dataset.concatenated("rewards").astype(np.float64)
    finite = rewards[np.isfinite(rewards)]
    lengths = np.array([len(e) for e in dataset.episodes])
    info = {
        "format": dataset.format,
        "path": str(path),
        "env_id": dataset.env_id,
        "episodes": len(dataset.episodes),
        "transitions": dataset.num_transitions,
        "obs_dim": dataset.obs_dim,
        "act_dim": dataset.act_dim,
        "reward_min": float(finite.min()) if len(finite) else None,
        "reward_max": float(finite.max()) if len(finite) else None,
        "reward_mean": float(finite.mean()) if len(finite) else None,
        "episode_length_min": int(lengths.min()),
        "episode_length_mean": float(lengths.mean()),
        "episode_length_max": int(lengths.max()),
        "terminals": int(dataset.concatenated("terminals").sum()),
        "timeouts": int(dataset.concatenated("timeouts").sum()),
        "nonfinite": {key: n for key, n in nonfinite_counts(dataset).items() if n},
        "extras": sorted(dataset.episodes[0].extras),
    }
    for key in ("ref_min_score", "ref_max_score"):
        if key in dataset.metadata:
            info[key] = dataset.metadata[key]
    return info


def format_info(info: dict) -> str:
    """A short human-readable table of `dataset_info` output."""

    def number(value: object) -> str:
        return f"{value:.4g}" if isinstance(value, float) else str(value)

    nonfinite = info["nonfinite"]
    rows = [
        ("path", info["path"]),
        ("format", info["format"]),
        ("env id", info["env_id"] or "(not recorded)"),
        (
            "episodes",
            f"{info['episodes']}  ({info['terminals']} terminal, {info['timeouts']} timeouts)",
        ),
        ("transitions", info["transitions"]),
        ("obs / act dim", f"{info['obs_dim']} / {info['act_dim']}"),
        (
            "episode length",
            f"min {info['episode_length_min']}  mean {number(info['episode_length_mean'])}  "
            f"max {info['episode_length_max']}",
        ),
        (
            "reward",
            f"min {number(info['reward_min'])}  mean {number(info['reward_mean'])}  "
            f"max {number(info['reward_max'])}",
        ),
        ("extras", ", ".join(info["extras"]) or "(none)"),
        (
            "NaN/inf",
            ", ".join(f"{k} {n}" for k, n in nonfinite.items()) if nonfinite else "none",
        ),
    ]
    if "ref_min_score" in info and "ref_max_score" in info:
        rows.append(("reference score", f"{info['ref_min_score']} .. {info['ref_max_score']}"))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)
