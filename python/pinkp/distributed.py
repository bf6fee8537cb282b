"""Training over several processes: ``torchrun --nproc_per_node N [--nnodes M ...] -m
pinkp.train`` (docs/training.md, "Several processes, GPUs and nodes").

Built on ``torch.distributed``, which torchrun drives, rather than on anything of the
project's own: torchrun sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` and
``LOCAL_WORLD_SIZE`` in every process it starts, and :func:`world_from_env` reads them (a plain
``python -m pinkp.train`` has none and is a world of one, unchanged). The process group is
``gloo`` on the CPU and ``nccl`` on CUDA (:func:`start`); the network is wrapped in
``DistributedDataParallel``, which averages the gradients over the ranks.

What makes N processes train as one: the trainer draws each epoch's order and every
augmentation from the same seeded generator on every rank, splits each global batch of
``[optim] batch_size`` windows into contiguous parts (:meth:`World.part`), and scales each
rank's loss by its part's share of the global batch (:func:`share`), so the averaged gradient
is the gradient of the one process's loss on the whole batch; the learning-rate rule stays the
one process's. Rank 0 alone writes checkpoints, logs, plots and progress bars.
"""

from __future__ import annotations

import contextlib
import datetime
import os
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.distributed as dist

from pinkp.errors import InputError
from pinkp.workers import usable_cores

#: Seconds a collective waits for the other ranks before it fails (``--timeout``): a rank
#: that dies or hangs makes the others stop with an error instead of waiting for ever.
DEFAULT_TIMEOUT = 1800.0


@dataclass(frozen=True)
class Part:
    """This process's rows ``start .. start + size`` of a global batch of ``total`` windows."""

    total: int
    start: int
    size: int

    @property
    def rows(self) -> slice:
        return slice(self.start, self.start + self.size)

    @classmethod
    def whole(cls, total: int) -> Part:
        return cls(total, 0, total)


@dataclass(frozen=True)
class World:
    """The processes of one training run: this one's ``rank`` of ``size``, and its
    ``local_rank`` of the ``local_size`` processes on its machine."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0
    local_size: int = 1

    @property
    def main(self) -> bool:
        """Whether this process writes the run's outputs (rank 0)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1

    def part(self, total: int) -> Part:
        """This rank's contiguous rows of a global batch of ``total`` windows: the first
        ``total % size`` ranks one more than the others."""
        base, extra = divmod(total, self.size)
        start = self.rank * base + min(self.rank, extra)
        return Part(total, start, base + (self.rank < extra))

    def sum(self, values: torch.Tensor) -> torch.Tensor:
        """``values`` summed over the ranks (every rank gets the sum; CPU tensors are sent
        through the device of the process group where it needs one)."""
        if not self.distributed:
            return values
        out = values.detach().clone().to(_group_device(), torch.float64)
        dist.all_reduce(out)
        return out.to(values.device)

    def gather(self, value: object) -> list[object]:
        """Every rank's ``value`` (picklable), in rank order."""
        if not self.distributed:
            return [value]
        out: list[object] = [None] * self.size
        dist.all_gather_object(out, value)
        return out

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    @contextlib.contextmanager
    def local_first(self) -> Iterator[None]:
        """Runs the body on each machine's local rank 0 first, then on its other ranks: for
        work that writes shared files once (generating the default dataset, its statistics,
        a lazy dataset's cache), which the others then read."""
        if self.local_rank != 0:
            self.barrier()
        yield
        if self.local_rank == 0:
            self.barrier()


def _group_device() -> torch.device:
    """Where the process group's collectives take tensors: the current GPU for nccl."""
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None:
        return default
    try:
        return int(value)
    except ValueError:
        raise InputError(f"environment variable {name}={value!r} is not an integer") from None


def world_from_env() -> World:
    """The world torchrun describes in the environment; a world of one without it."""
    size = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local_size = _env_int("LOCAL_WORLD_SIZE", size)
    local_rank = _env_int("LOCAL_RANK", rank)
    if not (size >= 1 and 0 <= rank < size and 0 <= local_rank < local_size <= size):
        raise InputError(
            f"inconsistent torchrun environment: RANK={rank} WORLD_SIZE={size} "
            f"LOCAL_RANK={local_rank} LOCAL_WORLD_SIZE={local_size}"
        )
    return World(rank, size, local_rank, local_size)


def set_threads(world: World) -> int:
    """Gives each of the ``local_size`` processes on this machine its share of the cores, for
    torch and for the Rust kinematics (rayon reads ``RAYON_NUM_THREADS`` when its pool starts,
    so this must run before the first kinematics call); a thread count the user set in
    ``RAYON_NUM_THREADS`` is kept. A world of one keeps every default. Returns the count."""
    threads = max(1, usable_cores() // world.local_size)
    if world.distributed:
        os.environ.setdefault("RAYON_NUM_THREADS", str(threads))
        torch.set_num_threads(threads)
    return threads


def rank_device(world: World, device: torch.device) -> torch.device:
    """This rank's device: its own GPU (``cuda:LOCAL_RANK``) on CUDA."""
    if device.type != "cuda" or not world.distributed:
        return device
    if world.local_rank >= torch.cuda.device_count():
        raise InputError(
            f"local rank {world.local_rank} needs a GPU of its own, but this machine has "
            f"{torch.cuda.device_count()}: start at most that many processes per node"
        )
    torch.cuda.set_device(world.local_rank)
    return torch.device("cuda", world.local_rank)


def start(world: World, device: torch.device, timeout: float = DEFAULT_TIMEOUT) -> None:
    """Joins the process group (``gloo`` on the CPU, ``nccl`` on CUDA) when there are
    several processes; ``timeout`` seconds bound every collective."""
    if not world.distributed or dist.is_initialized():
        return
    if timeout <= 0:
        raise InputError(f"--timeout must be positive, got {timeout}")
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(
        backend,
        rank=world.rank,
        world_size=world.size,
        timeout=datetime.timedelta(seconds=timeout),
        **({"device_id": device} if backend == "nccl" else {}),
    )


def stop() -> None:
    """Leaves the process group, if this process joined one."""
    if dist.is_initialized():
        dist.destroy_process_group()


def share(part: Part, world: World) -> float:
    """The factor on a rank's loss (a mean over its ``part.size`` windows) that makes the
    gradients ``DistributedDataParallel`` averages over the ranks the gradient of the mean
    over the global batch: ``size * world.size / total``."""
    return part.size * world.size / part.total
