"""Training step time with the physics-informed losses on vs off, at equal settings.

``python benchmarks/train_step.py [--config quick] [--steps 40]``: alternates, on the same
batches in one process, steps without the physics losses, with L_FK + L_DK as the trainer
computes them (all K horizon steps, 4 links, each subject's own model with the context joints
that move in its data: none for synthetic people), and with every context joint in the loss
models, as for real recordings where the spine, shoulders, elbows and knees all move; prints
the median step times and their ratios to the step without (the bar of issue 4: <= 1.5).
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import torch

from pinkp.config import Config
from pinkp.dataset.windows import context_joints
from pinkp.device import to_device
from pinkp.kinematics import KinematicModel
from pinkp.losses import PhysicsLoss
from pinkp.train import Trainer


def all_context_loss(trainer: Trainer) -> tuple[PhysicsLoss, int]:
    """The physics losses with every context joint (every non-predicted ancestor of a loss
    link) in each subject's model, and the number of those joints."""
    ds = trainer.train_set
    models, context = {}, ()
    for i, urdf in enumerate(ds.subject_urdfs):
        context = context_joints(KinematicModel.from_urdf(urdf), ds.joints, ds.links)
        models[i] = KinematicModel.from_urdf(urdf, ds.joints + context)
    loss = PhysicsLoss(models, ds.links, ds.tasks, ds.joints, context, ds.locomotion_tasks)
    return loss, len(context)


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
    full, c = all_context_loss(trainer)
    with_physics, as_trained = trainer.weights, trainer.physics
    without = replace(with_physics, fk=0.0, dk=0.0)
    variants = {
        "off": (without, as_trained),
        "on": (with_physics, as_trained),
        "all": (with_physics, full),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    for batch in batches:
        # The ground truth of all context joints (0 here: the cost does not depend on values).
        context = torch.zeros(*batch["s"].shape[:2], c, dtype=torch.float64)
        padded = batch | {"s_context": context, "sdot_context": context}
        for name, (weights, physics) in variants.items():
            trainer.weights, trainer.physics = weights, physics
            t0 = time.perf_counter()
            trainer.step(padded if name == "all" else batch)
            times[name].append(time.perf_counter() - t0)
    off, on, full_on = (statistics.median(times[k][5:]) for k in variants)
    o, d = config.optim, config.data
    moving = len(trainer.train_set.context_joints)
    print(f"device {trainer.device}, batch {o.batch_size}, horizon {d.horizon}, 4 links")
    print(f"step without physics losses:        {off * 1e3:7.1f} ms (median of {len(batches) - 5})")
    print(f"step with L_FK + L_DK as trained:   {on * 1e3:7.1f} ms ({moving} context joints)")
    print(f"step with all {c} context joints:    {full_on * 1e3:7.1f} ms (real recordings)")
    print(
        f"ratio on/off: {on / off:.2f}  (bar <= 1.5); with all context joints: {full_on / off:.2f}"
    )


if __name__ == "__main__":
    main()
