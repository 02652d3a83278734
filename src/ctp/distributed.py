"""Data-parallel process groups: torchrun's environment -> one group, else a single process.

`torchrun --nproc_per_node=K` sets RANK, WORLD_SIZE and LOCAL_RANK (and MASTER_ADDR/PORT).
`setup` joins that group (NCCL on CUDA, gloo on CPU) and gives each rank its device. Without those
variables, or with WORLD_SIZE=1, nothing is initialised and every helper answers for one process
without running a collective. docs/scale-out.md describes how training uses these helpers.
"""

from __future__ import annotations

import gc
import os
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel

from ctp.errors import CTPError


def is_distributed() -> bool:
    """True inside a process group of more than one rank."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def rank() -> int:
    """This process's rank (0 for a single process)."""
    return dist.get_rank() if is_distributed() else 0


def world_size() -> int:
    """Number of processes training together (1 for a single process)."""
    return dist.get_world_size() if is_distributed() else 1


def is_main() -> bool:
    """True on the rank that writes files (rank 0)."""
    return rank() == 0


def launch_rank() -> int:
    """The RANK torchrun gave this process (0 without it); valid before `setup` and after
    `shutdown`, when `rank()` answers 0 on every process."""
    return int(os.environ.get("RANK", "0"))


def _rank_device(device: torch.device) -> torch.device:
    """On CUDA, rank r of a node takes cuda:LOCAL_RANK and makes it current; CPU stays as given."""
    if device.type != "cuda":
        return device
    local = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    torch.cuda.set_device(local)
    return local


def setup(device: torch.device) -> tuple[torch.device, bool]:
    """Join torchrun's process group when WORLD_SIZE > 1.

    Returns (this rank's device, whether this call created the group and so should `shutdown`).
    A group that already exists (made by the caller) is used as it is.
    """
    if dist.is_available() and dist.is_initialized():
        return (_rank_device(device) if is_distributed() else device), False
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return device, False
    missing = [k for k in ("RANK", "MASTER_ADDR", "MASTER_PORT") if k not in os.environ]
    if missing:
        raise CTPError(f"WORLD_SIZE={world} is set but {missing[0]} is not: launch with torchrun")
    device = _rank_device(device)
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend, rank=int(os.environ["RANK"]), world_size=world)
    return device, True


def shutdown() -> None:
    """Leave the process group (no barrier: a rank that failed must not wait for the others).

    Objects that still hold the group (a DataParallel module in a reference cycle) are collected
    first, so that the group's threads are stopped here and not while the interpreter exits.
    """
    if dist.is_available() and dist.is_initialized():
        gc.collect()
        dist.destroy_process_group()
        gc.collect()


def barrier() -> None:
    """Wait until every rank gets here; a no-op for one process."""
    if not is_distributed():
        return
    if dist.get_backend() == "nccl":
        dist.barrier(device_ids=[torch.cuda.current_device()])
    else:
        dist.barrier()


def all_reduce_mean(x: Tensor) -> Tensor:
    """The mean of `x` over ranks (a new tensor of x's shape); `x` itself for one process."""
    if not is_distributed():
        return x
    out = x.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / dist.get_world_size()


def gather_objects(obj: Any) -> list[Any]:
    """[obj of rank 0, obj of rank 1, ...] on every rank (picklable objects); [obj] for one process."""
    if not is_distributed():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def per_rank_batch(batch_size: int, name: str) -> int:
    """The share B / K of a global batch B that each of K ranks draws; CTPError unless K divides B."""
    k = world_size()
    if batch_size % k:
        raise CTPError(f"{name}={batch_size} is not divisible by the {k} training processes")
    return batch_size // k


class DataParallel(DistributedDataParallel):
    """DistributedDataParallel that also answers the wrapped module's attributes.

    Losses read `model.cfg` or call `model.g(...)`; with this wrapper they take the DDP module in
    place of the plain one. Only `forward` goes through DDP's pre-forward bookkeeping; a method
    such as `CTMPrecond.g` runs on the module itself. That is sound as long as each backward
    follows at least one DDP forward with gradients: DDP's reducer hooks sit on the parameters'
    gradient accumulators and fire once per parameter per backward, whichever call built the graph.
    """

    def __getattr__(self, name: str) -> Any:
        try:
            return super().__getattr__(name)
        except AttributeError:
            if name == "module":
                raise
            return getattr(self.module, name)


def data_parallel(module: nn.Module) -> nn.Module:
    """`module` wrapped for gradient averaging across ranks, or `module` itself for one process.

    Every parameter that requires a gradient must get one in each backward that follows a
    forward through the wrapper (find_unused_parameters=False). Buffers are not re-broadcast on
    every forward: ours are constants that every rank builds identically.
    """
    if not is_distributed():
        return module
    return DataParallel(
        module, device_ids=None, find_unused_parameters=False, forward_sync_buffers=False
    )
