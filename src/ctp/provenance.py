"""Where a number came from: git commit, machine, device, date, command."""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

_COMMIT: str | None = None


def git_commit() -> str:
    """The checkout's HEAD commit (with "-dirty" when tracked files differ), or "unknown".

    Read once per process, at the first call, so that a long run reports the commit its code
    was loaded from even when the checkout moves on meanwhile (the CLI and the benchmarks call
    it at start).
    """
    global _COMMIT
    if _COMMIT is None:
        _COMMIT = _read_git_commit()
    return _COMMIT


def _read_git_commit() -> str:
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def device_name(device) -> str:
    """A human name for a torch device: the GPU model, or the CPU model and thread count."""
    import torch

    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"{cpu_model()} ({torch.get_num_threads()} threads)"


def command_line(argv: list[str] | None = None) -> str:
    """The command as a user re-types it: `python -m ctp` (`torchrun --nproc_per_node=K -m ctp`
    under K > 1 processes) and the `ctp` script go by their names, not by the paths the
    interpreter saw (a checkout's src/ctp/__main__.py, a virtual environment's bin/ctp); other
    programs (benchmark scripts) keep their path as given."""
    argv = list(sys.argv if argv is None else argv)
    program = Path(argv[0]) if argv else Path()
    if program.name == "__main__.py" and program.parent.name == "ctp":
        world = int(os.environ.get("WORLD_SIZE", "1"))
        launcher = ["python"] if world == 1 else ["torchrun", f"--nproc_per_node={world}"]
        argv[:1] = [*launcher, "-m", "ctp"]
    elif program.name == "ctp":
        argv[0] = "ctp"
    return " ".join(shlex.quote(a) for a in argv)


def provenance(device="cpu") -> dict:
    """Commit, device, date, command and Python; "malloc" where the process keeps freed memory
    (`ctp.memory.keep_freed_memory`), which moves timings, not results."""
    from ctp.memory import freed_memory_kept

    return {
        "git_commit": git_commit(),
        "device": device_name(device),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": command_line(),
        "python": platform.python_version(),
        **({"malloc": "freed memory kept"} if freed_memory_kept() else {}),
    }
