"""Determinism and distribution of the pretraining loop: global batches that depend only on (seed, epoch)
(`GlobalBatchSampler`), per-micro-batch mask generators, and the process-group helpers (torchrun, or
`spawn_local` for several local processes)."""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset
from torch.utils.data.distributed import DistributedSampler


# =====================================================================================
# Sampling and masks
# =====================================================================================


class GlobalBatchSampler(DistributedSampler):
    """A ``DistributedSampler`` that deals out whole *global* batches.

    The epoch's permutation is ``randperm(n)`` seeded with ``seed + epoch`` (as in
    ``DistributedSampler``); it is cut into ``n // global_batch`` global batches (the rest is
    dropped) and rank ``r`` yields the contiguous slice ``[r*m, (r+1)*m)`` of each, with
    ``m = global_batch / world``. Any world size therefore sees the same global batches.
    :meth:`set_epoch` can skip the first batches (resume) and cap the count (``steps_per_epoch``).
    """

    def __init__(self, dataset: Dataset, global_batch: int, num_replicas: int = 1, rank: int = 0, seed: int = 0):
        if global_batch % num_replicas:
            raise ValueError(f"global batch {global_batch} is not divisible by the world size {num_replicas}")
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed, drop_last=True)
        self.global_batch = int(global_batch)
        self.per_rank = self.global_batch // num_replicas
        self.full_batches = len(dataset) // self.global_batch
        self.start_batch = 0
        self.max_batches: int | None = None

    @property
    def batches_per_epoch(self) -> int:
        n = self.full_batches
        return n if self.max_batches is None else min(n, self.max_batches)

    def set_epoch(self, epoch: int, start_batch: int = 0, max_batches: int | None = None) -> None:  # type: ignore[override]
        super().set_epoch(epoch)
        self.start_batch = int(start_batch)
        self.max_batches = max_batches

    def epoch_batches(self) -> list[list[int]]:
        """This rank's index lists for the remaining batches of the epoch."""
        g = torch.Generator()
        g.manual_seed(self.seed + self.epoch)
        perm = torch.randperm(len(self.dataset), generator=g).tolist()
        out = []
        for b in range(self.start_batch, self.batches_per_epoch):
            lo = b * self.global_batch + self.rank * self.per_rank
            out.append(perm[lo : lo + self.per_rank])
        return out

    def __iter__(self) -> Iterator[int]:
        for batch in self.epoch_batches():
            yield from batch

    def __len__(self) -> int:
        return max(0, self.batches_per_epoch - self.start_batch) * self.per_rank


def mask_generator(seed: int, step: int, micro_index: int, device: torch.device | str = "cpu", stream: int = 0) -> torch.Generator:
    """The generator of the MAE masks of one micro-batch (``stream`` 0 = training, 1 = validation)."""
    state = np.random.SeedSequence([int(seed), int(stream), int(step), int(micro_index)]).generate_state(2, np.uint32)
    g = torch.Generator(device=torch.device(device))
    g.manual_seed(int(state[0]) << 31 | int(state[1] >> 1))
    return g


# =====================================================================================
# Distributed helpers
# =====================================================================================


@dataclass
class _Dist:
    world: int = 1
    rank: int = 0
    local_rank: int = 0
    initialized_here: bool = False

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value in (None, ""):
        return default
    try:
        return int(value)
    except ValueError as err:
        raise ValueError(f"environment variable {name}={value!r} is not an integer") from err


def _init_distributed(device: torch.device | None) -> tuple[_Dist, torch.device]:
    world = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local = _env_int("LOCAL_RANK", rank)
    if device is None:
        device = torch.device(f"cuda:{local}") if torch.cuda.is_available() else torch.device("cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    dist = _Dist(world, rank, local)
    if world > 1:
        import torch.distributed as td

        if not td.is_initialized():
            backend = "nccl" if device.type == "cuda" else "gloo"
            td.init_process_group(backend=backend, init_method="env://", world_size=world, rank=rank)
            dist.initialized_here = True
    return dist, device


def _all_reduce_sum(x: torch.Tensor, dist: _Dist) -> torch.Tensor:
    if dist.enabled:
        import torch.distributed as td

        td.all_reduce(x, op=td.ReduceOp.SUM)
    return x


def _barrier(dist: _Dist) -> None:
    if dist.enabled:
        import torch.distributed as td

        td.barrier()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _spawn_entry(rank: int, world: int, port: int, threads: int, fn: Callable, args: tuple, kwargs: dict) -> None:
    os.environ.update({
        "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "WORLD_SIZE": str(world),
        "RANK": str(rank), "LOCAL_RANK": str(rank),
    })
    if threads > 0:
        torch.set_num_threads(threads)
    fn(*args, **kwargs)


def spawn_local(
    world: int,
    fn: Callable,
    args: Sequence[Any] = (),
    kwargs: dict[str, Any] | None = None,
    port: int | None = None,
    threads: int = 1,
) -> None:
    """Run ``fn(*args, **kwargs)`` in ``world`` fresh processes (``torch.multiprocessing.spawn``) that look
    like a ``torchrun`` launch on 127.0.0.1 (``WORLD_SIZE``/``RANK``/``LOCAL_RANK`` set; the
    process group is created by :func:`pretrain`). ``fn`` must be importable (module level)."""
    import torch.multiprocessing as tmp

    tmp.spawn(_spawn_entry, args=(world, port or free_port(), threads, fn, tuple(args), dict(kwargs or {})),
              nprocs=world, join=True)
