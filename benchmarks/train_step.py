"""Training step time with the physics-informed losses on vs off, at equal settings.

``python benchmarks/train_step.py [--config quick] [--steps 40]``: alternates steps with
L_FK + L_DK (all K horizon steps, 4 links, each subject's own model) and without them on the
same batches, in one process, and prints the median step times and their ratio (the bar of
issue 4: <= 1.5).
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import torch

from pinkp.config import Config
from pinkp.train import Trainer, to_device


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default=None)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    config = Config.load(args.config)
    trainer = Trainer(config, "/tmp/pinkp_train_step", progress=False)
    order = torch.randperm(len(trainer.train_set), generator=torch.Generator().manual_seed(0))
    batches = [
        to_device(trainer.train_set[i], trainer.device)
        for i in order[: config.optim.batch_size * args.steps].split(config.optim.batch_size)
    ]
    with_physics = trainer.weights
    without = replace(with_physics, fk=0.0, dk=0.0)
    times: dict[str, list[float]] = {"off": [], "on": []}
    for batch in batches:
        for name, weights in (("off", without), ("on", with_physics)):
            trainer.weights = weights
            t0 = time.perf_counter()
            trainer.step(batch)
            times[name].append(time.perf_counter() - t0)
    off, on = (statistics.median(times[k][5:]) for k in ("off", "on"))
    o, d = config.optim, config.data
    print(f"device {trainer.device}, batch {o.batch_size}, horizon {d.horizon}, 4 links")
    print(f"step without physics losses: {off * 1e3:7.1f} ms (median of {len(batches) - 5})")
    print(f"step with L_FK + L_DK:       {on * 1e3:7.1f} ms")
    print(f"ratio on/off: {on / off:.2f}  (bar <= 1.5)")


if __name__ == "__main__":
    main()
