"""What tests/test_distributed.py starts under torchrun (and in one plain process, as its
reference): not a test module itself.

``python tests/distributed_worker.py step CONFIG OUT``: one training step, in float64, on the
first global batch of epoch 0 (every rank its part, :meth:`pinkp.train.Trainer.train_batch`),
then rank 0 saves the network's parameters to OUT.

``python tests/distributed_worker.py die CONFIG OUT``: ``pinkp.train.main`` whose last rank
(rank 1 of 2; the only one in a plain process) dies (``os._exit``) in its seventh step, as a
crashed or killed process would.

``python tests/distributed_worker.py hang CONFIG OUT``: the same with rank 1 stuck in its
seventh step instead (``--timeout 10``): rank 0 must give up with an error.
"""

from __future__ import annotations

import os
import sys
import time

import torch

from pinkp import train
from pinkp.config import Config
from pinkp.distributed import set_threads, start, stop, world_from_env


def one_step(config_path: str, out: str) -> None:
    world = world_from_env()
    set_threads(world)
    torch.set_default_dtype(torch.float64)  # parameters in float64: exact comparisons
    to_device = train.to_device
    train.to_device = lambda batch, device: {  # and the batches' float32 inputs too
        k: v.double() if v.is_floating_point() else v for k, v in to_device(batch, device).items()
    }
    config = Config.load(config_path)
    start(world, torch.device("cpu"), timeout=120)
    try:
        trainer = train.Trainer(config, out + ".run", progress=False, world=world)
        generator = torch.Generator().manual_seed(config.run.seed * 100_003)
        order = torch.randperm(len(trainer.train_set), generator=generator)
        trainer.train_batch(order[: config.optim.batch_size], generator)
        if world.main:
            torch.save({k: v.detach().clone() for k, v in trainer.net.state_dict().items()}, out)
    finally:
        stop()


def fail_in_step_seven(config_path: str, out: str, hang: bool) -> int:
    step = train.Trainer._step

    def failing(self, batch, part=None):
        if self.world.rank == self.world.size - 1 and self.steps == 6:
            if hang:
                time.sleep(600)
            os._exit(17)
        return step(self, batch, part)

    train.Trainer._step = failing
    args = ["--config", config_path, "--out", out, "--no-progress", "--timeout", "10"]
    return train.main(args)


if __name__ == "__main__":
    what, config_path, out = sys.argv[1:4]
    if what == "step":
        one_step(config_path, out)
    elif what in ("die", "hang"):
        raise SystemExit(fail_in_step_seven(config_path, out, hang=what == "hang"))
    else:
        raise SystemExit(f"unknown worker {what!r}")
