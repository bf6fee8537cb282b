"""Training step time with the physics-informed losses on vs off, at equal settings, per device
and kinematics implementation.

``python benchmarks/train_step.py [--config quick] [--steps 40] [--devices cpu,cuda]``: for each
device (the CPU, and CUDA where there is one), alternates, on the same batches in one process,
steps without the physics losses, with L_FK + L_DK as the trainer computes them (all K horizon
steps, 4 links, each subject's own model with the context joints that move in its data: none
for synthetic people), and with every context joint in the loss models, as for real recordings
where the spine, shoulders, elbows and knees all move, each with the Rust kinematics (the
fused op on host memory: on a GPU the physics batch goes to the host and back) and with the
torch-native ones (:mod:`pinkp.kinematics_torch`, on the training device). Prints the median
seconds per step, the kinematics' share of the step (the time the physics losses add, over
the step with them) and the ratios to the step without (the bar of issue 4: <= 1.5).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Callable
from dataclasses import replace

import torch

from pinkp.config import Config
from pinkp.dataset.windows import context_joints
from pinkp.device import to_device
from pinkp.kinematics import KinematicModel
from pinkp.losses import KINEMATICS, PhysicsLoss
from pinkp.train import Trainer


def all_context_loss(trainer: Trainer, kinematics: str) -> tuple[PhysicsLoss, int]:
    """The physics losses with every context joint (every non-predicted ancestor of a loss
    link) in each subject's model, and the number of those joints."""
    ds = trainer.train_set
    models, context = {}, ()
    for i, urdf in enumerate(ds.subject_urdfs):
        context = context_joints(KinematicModel.from_urdf(urdf), ds.joints, ds.links)
        models[i] = KinematicModel.from_urdf(urdf, ds.joints + context)
    loss = PhysicsLoss(
        models, ds.links, ds.tasks, ds.joints, context, ds.locomotion_tasks, kinematics=kinematics
    )
    return loss, len(context)


def measure(config: Config, device: str, steps: int) -> list[str]:
    """The report lines of one device: every variant's median step time."""
    config = copy.deepcopy(config)
    config.run.device = device
    trainer = Trainer(config, f"/tmp/pinkp_train_step_{device}", progress=False)
    if not hasattr(trainer, "kinematics"):
        raise SystemExit("this Trainer has no [loss] kinematics: cannot switch implementations")
    sync: Callable[[], None] = (
        torch.cuda.synchronize if trainer.device.type == "cuda" else (lambda: None)
    )
    order = torch.randperm(len(trainer.train_set), generator=torch.Generator().manual_seed(0))
    batches = [
        to_device(trainer.train_set[i], trainer.device)
        for i in order[: config.optim.batch_size * steps].split(config.optim.batch_size)
    ]
    with_physics = trainer.weights
    without = replace(with_physics, fk=0.0, dk=0.0)
    ds = trainer.train_set
    # name -> (weights, kinematics, physics loss, every context joint in the models)
    variants: dict[str, tuple] = {"off": (without, "rust", trainer.physics, False)}
    c = 0
    for kinematics in KINEMATICS:
        physics = PhysicsLoss.for_dataset(ds, kinematics=kinematics)
        full, c = all_context_loss(trainer, kinematics)
        variants[f"on {kinematics}"] = (with_physics, kinematics, physics, False)
        variants[f"all {kinematics}"] = (with_physics, kinematics, full, True)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for batch in batches:
        # The ground truth of all context joints (0 here: the cost does not depend on values).
        context = torch.zeros(*batch["s"].shape[:2], c, dtype=torch.float64, device=trainer.device)
        padded = batch | {"s_context": context, "sdot_context": context}
        for name, (weights, kinematics, physics, every) in variants.items():
            trainer.weights, trainer.kinematics, trainer.physics = weights, kinematics, physics
            sync()
            t0 = time.perf_counter()
            trainer.step(padded if every else batch)
            sync()
            times[name].append(time.perf_counter() - t0)
    warm = min(5, len(batches) - 1)
    median = {k: statistics.median(v[warm:]) for k, v in times.items()}
    off = median["off"]
    o, d = config.optim, config.data
    moving = len(ds.context_joints)
    where = torch.cuda.get_device_name() if trainer.device.type == "cuda" else "CPU"
    lines = [
        f"device {trainer.device} ({where}), batch {o.batch_size}, horizon {d.horizon}, 4 links, "
        f"median of {len(batches) - warm} steps, {torch.get_num_threads()} torch threads",
        f"  without physics losses: {off:8.4f} s per step",
    ]
    for kinematics in KINEMATICS:
        label = "Rust (host)" if kinematics == "rust" else f"torch ({trainer.device.type})"
        for key, what in (
            (f"on {kinematics}", f"{moving} context joints (as trained)"),
            (f"all {kinematics}", f"all {c} context joints (real recordings)"),
        ):
            t = median[key]
            lines.append(
                f"  L_FK + L_DK, {label}, {what}: {t:8.4f} s; kinematics "
                f"{100 * (t - off) / t:4.1f} % of the step; ratio on/off {t / off:.2f} (bar <= 1.5)"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default=None)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument(
        "--devices", default=None, help="comma-separated, default: cpu, and cuda where available"
    )
    args = parser.parse_args()
    config = Config.load(args.config)
    devices = args.devices.split(",") if args.devices else ["cpu"]
    if args.devices is None and torch.cuda.is_available():
        devices.append("cuda")
    for device in devices:
        for line in measure(config, device, args.steps):
            print(line, flush=True)
    if not torch.cuda.is_available():
        print("no CUDA device here (torch.cuda.is_available() is False): GPU steps not measured")


if __name__ == "__main__":
    main()
