"""The process group a trainer runs in: one process, or DDP under ``torchrun``.

``torchrun --nproc_per_node=N`` sets ``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK``;
:func:`setup_distributed` joins the group they describe (gloo on CPU, nccl on GPU), or adopts one
the caller already initialised. Without them it is a one-process "group" whose collectives are
no-ops, so the trainer has a single code path.

Examples:
    >>> group = setup_distributed("cpu")  # no torchrun: one process
    >>> group.active, group.main, group.broadcast_float(0.25), group.gather([1])
    (False, True, 0.25, [[1]])
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist


def resolve_device(setting: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> ``cuda:<local_rank>`` when CUDA is available, else CPU; a bare ``cuda`` gets
    the local rank's GPU."""
    if setting == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    device = torch.device(setting)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", local_rank)
    return device


@dataclass
class Distributed:
    """Rank, world size and local rank of this process; ``owns_group``: :meth:`close` ends it."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        """Rank 0: validates, logs and writes the files."""
        return self.rank == 0

    def broadcast_float(self, value: float, device: torch.device | None = None) -> float:
        """Rank 0's ``value`` on every rank (nccl needs ``device`` to be this rank's GPU)."""
        if not self.active:
            return float(value)
        shared = torch.tensor([value], dtype=torch.float64, device=device)
        dist.broadcast(shared, src=0)
        return float(shared.item())

    def gather(self, obj: Any) -> list[Any]:
        """Every rank's ``obj``, in rank order, on every rank."""
        if not self.active:
            return [obj]
        gathered: list[Any] = [None] * self.world_size
        dist.all_gather_object(gathered, obj)
        return gathered

    def close(self) -> None:
        """End the process group if :func:`setup_distributed` started it."""
        if self.owns_group:
            dist.destroy_process_group()
            self.owns_group = False


def setup_distributed(device_setting: str) -> Distributed:
    """Join the ``torchrun`` group (or adopt an initialised one); one process without either."""
    if dist.is_available() and dist.is_initialized():
        return Distributed(dist.get_rank(), dist.get_world_size(),
                           int(os.environ.get("LOCAL_RANK", dist.get_rank())))
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return Distributed()
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    uses_cuda = resolve_device(device_setting, local_rank).type == "cuda"
    if uses_cuda:
        torch.cuda.set_device(local_rank)
    dist.init_process_group(backend="nccl" if uses_cuda else "gloo")
    return Distributed(dist.get_rank(), dist.get_world_size(), local_rank, owns_group=True)
