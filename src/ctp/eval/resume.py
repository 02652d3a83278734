"""An evaluation's progress on disk, so that one stopped part-way resumes where it stopped.

While `ctp.eval.workflow.evaluate_run` works, every process writes the episodes it has finished,
after each batch, to its own part file in `<out>.partial/`. `--resume` reads every part there,
checks that each one evaluated the same thing (`evaluation_key`: the run folder's weights,
config and normalisers, the planner settings, the task, episodes and seed), runs only the
episodes that no part finished, and merges them all (`ctp.eval.rollout.merge_runs`) into the
results, whose `parts` list says which commit, machine, date and command ran which episodes.
The folder is removed once the results are written. With the planner's per-episode noise seeds
the per-episode scores equal those of one uninterrupted run on the same device.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

from ctp.errors import CTPError
from ctp.eval.rollout import EvalRun
from ctp.provenance import provenance
from ctp.training.checkpoint import write_json

PART_FORMAT = 1  # the layout of a part file; a part of another layout is refused
RUN_FILES = ("config.json", "normalizers.json")  # with every *.safetensors of the run folder
_SAVED = [f.name for f in dataclasses.fields(EvalRun) if f.name != "recordings"]
PART_INFO = ("session", "episodes", "wall_seconds", "git_commit", "device", "command", "date")
KEY_DEFAULTS = {"workers": 1, "critic_pessimism": 0.0}  # added after parts were saved without them
RUN_ADDED = ("final_states",)  # EvalRun lists added after parts were saved without them


def partial_dir(out: Path) -> Path:
    """The folder that holds the parts of the evaluation whose results go to `out`."""
    return out.with_name(out.name + ".partial")


def run_digest(run_dir: Path) -> str:
    """sha256 over the run folder's weights, config and normalisers, by file name."""
    h = hashlib.sha256()
    names = sorted({*RUN_FILES, *(p.name for p in run_dir.glob("*.safetensors"))})
    for name in names:
        path = run_dir / name
        if path.is_file():
            h.update(name.encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def evaluation_key(run_dir: Path, planner: Any, env_id: str, **settings: Any) -> dict[str, Any]:
    """What an evaluation's per-episode results depend on; parts resume only with an equal key.

    `settings`: the evaluation's own (episodes, seed, goal_inpainting). The device, thread
    count and number of environments in lock-step are recorded per part instead.
    """
    return {
        "run": run_digest(run_dir),
        "env": env_id,
        "sampler": planner.sampler,
        "steps": int(planner.steps),
        "candidates": int(planner.candidates),
        "schedule": planner.schedule,
        "critic_pessimism": float(getattr(planner, "pessimism", 0.0)),
        "precision": "bf16" if getattr(planner, "amp", False) else "fp32",
        "compiled": bool(getattr(planner, "compiled", False)),
        "workers": int(getattr(planner, "workers", 1)),
        **settings,
    }


def _run_json(run: EvalRun) -> dict[str, Any]:
    return {name: getattr(run, name) for name in _SAVED}


def _read_part(path: Path, key: dict[str, Any]) -> tuple[EvalRun, dict[str, Any]]:
    try:
        part = json.loads(path.read_text())
        fmt, part_key, saved, info = part["format"], part["key"], part["run"], part["part"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CTPError(f"{path} is not a readable evaluation part ({e})") from e
    if fmt != PART_FORMAT:
        raise CTPError(f"{path} has part format {fmt!r}; this version reads {PART_FORMAT}")
    if not all(isinstance(x, dict) for x in (part_key, saved, info)):
        raise CTPError(f"{path} is not a readable evaluation part (key, run or part not an object)")
    missing = [k for k in PART_INFO if k not in info]
    if missing:
        raise CTPError(f"{path} is not a readable evaluation part (its part lacks {missing[0]!r})")
    part_key = KEY_DEFAULTS | part_key
    differ = [k for k in sorted({*key, *part_key}) if key.get(k) != part_key.get(k)]
    if differ:
        k = differ[0]
        raise CTPError(
            f"{path} evaluated {k}={part_key.get(k)!r}, this evaluation has {key.get(k)!r}: "
            f"delete {path.parent} to start again, or give the settings it was started with"
        )
    for name in RUN_ADDED:
        if name not in saved and isinstance(saved.get("episodes"), list):
            saved[name] = [None] * len(saved["episodes"])
    try:
        run = EvalRun(**{name: saved[name] for name in _SAVED})
    except (KeyError, TypeError) as e:
        raise CTPError(f"{path} is not a readable evaluation part (missing {e})") from e
    return run, info


class Progress:
    """One process's part file in `<out>.partial/`, rewritten after every batch (`save`).

    session: the same string for every process of one start (they run side by side).
    """

    def __init__(self, out: Path, key: dict[str, Any], device: Any, session: str, rank: int):
        self.folder = partial_dir(out)
        self.key = key
        self.path = self.folder / f"part-{session}-rank{rank}.json"
        self.info = provenance(device) | {"session": session}

    def earlier(self) -> list[tuple[EvalRun, dict[str, Any]]]:
        """Every part already in the folder (runs and their provenance), checked against the key."""
        if not self.folder.is_dir():
            return []
        return [_read_part(p, self.key) for p in sorted(self.folder.glob("part-*.json"))]

    @staticmethod
    def tally(run: EvalRun) -> dict[str, Any]:
        """How many episodes `run` holds and the seconds they took."""
        return {"episodes": len(run.episodes), "wall_seconds": float(run.wall_seconds)}

    def save(self, run: EvalRun) -> None:
        """Write this process's episodes finished so far (atomically; recordings are left out)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        part = {"format": PART_FORMAT, "key": self.key, "run": _run_json(run)}
        write_json(self.path, part | {"part": self.info | self.tally(run)})

    def remove(self) -> None:
        """Delete the folder of parts (after the merged results are written)."""
        shutil.rmtree(self.folder, ignore_errors=True)


def session_wall_seconds(parts: list[dict[str, Any]]) -> float:
    """The wall time of an evaluation made of `parts`: the processes of one session ran side by
    side (their slowest counts), the sessions one after another (they add up)."""
    slowest: dict[str, float] = {}
    for part in parts:
        s = part["session"]
        slowest[s] = max(slowest.get(s, 0.0), float(part["wall_seconds"]))
    return sum(slowest.values())


def joined(values: list[str]) -> str:
    """Distinct values in first-seen order, joined with " + " (one value stays as it is)."""
    return " + ".join(dict.fromkeys(values))
