"""Train PINKP: ``python -m pinkp.train [--config configs/NAME.toml] [--out runs/NAME] [--resume]``.

Trains on the default synthetic dataset (generated first if missing) unless the config names
another folder (``[data] folder``) or several (``[data] folders``: their windows together, each
subject with its own URDF, statistics over the union of their training splits). Every epoch:
a progress bar with the live loss terms, validation on the validation subjects, ``last.pt``
and (when validation improves) ``best.pt`` written atomically, a line of ``metrics.jsonl`` and
``loss_curve.png``. ``--resume`` continues from ``last.pt`` exactly as an uninterrupted run
would (shuffling is a function of seed and epoch).

With ``[optim] ema`` the network that is validated, saved (``best.pt``, ``last.pt``'s
``weights``) and run in the training's closed loop is an exponential moving average of the
trained weights (``last.pt`` keeps the trained ones too, for ``--resume``).

``[model] kind`` picks the network (PINKP or a baseline, :mod:`pinkp.nets`); the checkpoint
format is :mod:`pinkp.checkpoint`.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pinkp.body import LOSS_LINKS, PAPER_JOINTS
from pinkp.checkpoint import describe, read_checkpoint, save_checkpoint
from pinkp.config import Config, DataConfig
from pinkp.data import WindowDataset
from pinkp.data.imu import sensor_frame
from pinkp.data.synth import ensure_default_dataset
from pinkp.data.windows import NETWORK_INPUTS, PHYSICS_KEYS
from pinkp.errors import InputError, PinkpError
from pinkp.losses import LossWeights, PhysicsLoss, data_losses, relative_weights
from pinkp.nets import build_network
from pinkp.runtime.closed_loop import closed_loop_states

TERMS = ("pos", "vel", "fk", "dk")


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("device 'cuda' requested but CUDA is not available")
    return torch.device(name)


def dataset_folders(config: Config) -> tuple[Path, ...]:
    """The config's dataset folders (relative paths from the working directory; an empty
    entry is the default synthetic dataset), or the default synthetic dataset."""
    d = config.data
    if d.folders:
        return tuple(Path(f) if f else ensure_default_dataset() for f in d.folders)
    return (Path(d.folder),) if d.folder else (ensure_default_dataset(),)


def to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def perturb_buffers(
    batch: dict[str, torch.Tensor], data: DataConfig, generator: torch.Generator
) -> dict[str, torch.Tensor]:
    """``batch`` with the buffers of a ``data.buffer_noise_fraction`` of its windows perturbed:
    per window and joint, ``s`` gets an offset and a drift that grows linearly to the newest
    state (each ``N(0, buffer_noise)``; the closed loop's error is largest there), ``ṡ`` an
    offset ``N(0, buffer_noise_sdot)``. The perturbed windows count as the closed loop
    (``buffer_loop``, for a network told its buffer's source). The generator makes it a
    function of the seed, the epoch and the batch, so a resumed run sees the same
    perturbations."""
    s, sdot = batch["s_buffer"], batch["sdot_buffer"]
    b, m, n = s.shape
    pick = (torch.rand(b, 1, 1, generator=generator) < data.buffer_noise_fraction).to(s)
    offset, drift, velocity = (torch.randn(b, 1, n, generator=generator) for _ in range(3))
    ramp = torch.linspace(1.0 / m, 1.0, m)[None, :, None]
    noisy = dict(batch)
    noisy["s_buffer"] = s + pick * data.buffer_noise * (offset + drift * ramp).to(s)
    noisy["sdot_buffer"] = sdot + pick * data.buffer_noise_sdot * velocity.to(sdot)
    noisy["buffer_loop"] = torch.maximum(_loop_flags(batch), pick.flatten().cpu())
    return noisy


def _loop_flags(batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """``(B,)``: 1 for the windows whose buffer is not the ground truth (0 for all when the
    batch does not say)."""
    return batch.get("buffer_loop", torch.zeros(len(batch["s_buffer"])))


def mix_loop_buffers(
    batch: dict[str, torch.Tensor], fraction: float, generator: torch.Generator
) -> dict[str, torch.Tensor]:
    """``batch`` with a ``fraction`` of its windows reading their buffers from the closed
    loop (``s_buffer_loop``, ``sdot_buffer_loop``) instead of the ground truth, flagged in
    ``buffer_loop``; the loop buffers are dropped."""
    mixed = {k: v for k, v in batch.items() if not k.endswith("_buffer_loop")}
    pick = torch.rand(len(batch["s_buffer"]), 1, 1, generator=generator) < fraction
    for key in ("s_buffer", "sdot_buffer"):
        mixed[key] = torch.where(pick, batch[f"{key}_loop"], batch[key])
    mixed["buffer_loop"] = torch.maximum(_loop_flags(batch), pick.flatten().float())
    return mixed


#: The future keys that are rates (zero for a person at rest); the others are poses.
_RATE_KEYS = ("sdot", "base_twist", "link_v", "sdot_context")


class StillPostures:
    """Moves the frozen person of :func:`freeze_windows` into a posture near the window's:
    each predicted joint offset by a normal draw of ``spread`` times its training standard
    deviation, within the subject's joint limits. Each subject's model (the physics losses'
    own, :meth:`WindowDataset.loss_models`) gives the new posture's link poses, and the IMU
    orientations are the recorded ones turned by the change of their sensor frames, so their
    noise stays. The synthetic person stands still only in the postures it stands in, and a
    network trained on those predicts a real person, still in another, moving back towards
    them (GAMES-105's ``idle``, its hips rotated 18 deg: 0.35 deg of predicted change at t = 30
    with every input held still, where the person holds; 0.25 with a spread of 0.5)."""

    def __init__(self, dataset: WindowDataset, spread: float):
        self.models = dataset.loss_models()
        self.links, self.context = list(dataset.links), list(dataset.context_joints)
        self.n = len(dataset.joints)
        self.imu_frames = {
            key: [sensor_frame(model, link) for link in dataset.imu_links]
            for key, model in self.models.items()
        }
        self.std = spread * torch.as_tensor(dataset.normalization.s[1], dtype=torch.float64)

    def __call__(
        self, frozen: dict[str, torch.Tensor], pick: torch.Tensor, generator: torch.Generator
    ) -> None:
        """Moves the windows ``pick`` of ``frozen`` (held by :func:`freeze_windows`) in place."""
        rows = pick.nonzero().squeeze(1)
        old = frozen["s"][rows, 0].double()
        offset = torch.randn(old.shape, generator=generator, dtype=torch.float64) * self.std
        subjects = frozen["subject"][rows]
        for subject in subjects.unique().tolist():
            mine = subjects == subject
            index = rows[mine]
            model = self.models[subject]
            limits = torch.as_tensor(model.joint_limits[: self.n])
            new = torch.clamp(old[mine] + offset[mine], limits[:, 0], limits[:, 1])
            columns = [self.context.index(j) for j in model.joint_names[self.n :]]
            context = frozen["s_context"][index, 0][:, columns].numpy()
            base = frozen["base_pose"][index, 0].numpy()
            frames = [*self.links, *self.imu_frames[subject]]
            before, after = (
                model.forward_kinematics(frames, base, np.concatenate([q.numpy(), context], -1))
                for q in (old[mine], new)
            )
            links, imus = slice(0, len(self.links)), slice(len(self.links), None)
            turn = after[:, imus, :3, :3] @ np.swapaxes(before[:, imus, :3, :3], -1, -2)
            ori = frozen["ori"][index].double().unflatten(-1, (3, 3))  # (R, W, I, 3, 3)
            ori = torch.as_tensor(turn)[:, None] @ ori
            frozen["ori"][index] = ori.flatten(-2).to(frozen["ori"].dtype)
            for key in ("s", "s_buffer"):
                frozen[key][index] = new[:, None].to(frozen[key].dtype)
            pose = torch.as_tensor(after[:, links])
            frozen["link_p"][index] = pose[:, None, :, :3, 3].to(frozen["link_p"].dtype)
            frozen["link_R"][index] = pose[:, None, :, :3, :3].to(frozen["link_R"].dtype)


def freeze_windows(
    batch: dict[str, torch.Tensor],
    fraction: float,
    generator: torch.Generator,
    postures: StillPostures | None = None,
) -> dict[str, torch.Tensor]:
    """``batch`` with a ``fraction`` of its windows replaced by the person at rest in the
    posture of the window's current frame (the first future step), or, with ``postures``,
    in one near it (:class:`StillPostures`): IMU orientations and joint positions held, free
    accelerations and every rate zero, past and future alike, the buffer ground truth. The
    synthetic person is hardly ever perfectly still, least of all in the postures it passes
    through while moving (a knee bent by 25 deg, an arm held out sideways); real people stop
    in any of them, and without such windows the network predicts motion from the posture
    alone. A function of the generator, as :func:`perturb_buffers`."""
    b = len(batch["s_buffer"])
    pick = torch.rand(b, generator=generator) < fraction
    if not bool(pick.any()):
        return batch
    frozen = dict(batch)

    def hold(key: str, value: torch.Tensor) -> None:
        frozen[key] = batch[key].clone()
        frozen[key][pick] = value[pick].unsqueeze(1).expand_as(batch[key][pick])

    hold("acc", torch.zeros_like(batch["acc"][:, -1]))
    hold("ori", batch["ori"][:, -1])
    hold("s_buffer", batch["s"][:, 0])
    hold("sdot_buffer", torch.zeros_like(batch["sdot"][:, 0]))
    for key in ("s", "sdot", *PHYSICS_KEYS):
        current = batch[key][:, 0]
        hold(key, torch.zeros_like(current) if key in _RATE_KEYS else current)
    frozen["buffer_loop"] = torch.where(pick, 0.0, _loop_flags(batch))
    if postures is not None:
        postures(frozen, pick, generator)
    return frozen


class Trainer:
    """One training run: data, network, losses, optimiser, and its output folder."""

    def __init__(self, config: Config, out: Path, progress: bool = True):
        self.config, self.out, self.progress = config, Path(out), progress
        torch.manual_seed(config.run.seed)
        self.device = pick_device(config.run.device)
        self.folders = dataset_folders(config)
        d = config.data
        common = dict(joints=PAPER_JOINTS, links=LOSS_LINKS, window=d.window, horizon=d.horizon)
        self.train_set = WindowDataset(self.folders, "train", stride=d.stride, **common)
        self.val_set = WindowDataset(self.folders, "val", stride=d.eval_stride, **common)
        self.net = build_network(
            config, PAPER_JOINTS, self.train_set.normalization, len(self.train_set.imu_links)
        )
        self.net.to(self.device)
        self.weights = LossWeights(**vars(config.loss))
        self.physics = PhysicsLoss.for_dataset(self.train_set)
        self.still_postures = (
            StillPostures(self.train_set, d.still_posture_spread)
            if d.still_fraction and d.still_posture_spread
            else None
        )
        o = config.optim
        if not 0 <= o.ema < 1:
            raise InputError(f"[optim] ema = {o.ema}: expected 0 (off) <= ema < 1")
        # The network that is validated, saved and run in the closed loop: the trained one,
        # or with ``ema`` an exponential moving average of its weights over the steps.
        self.average = copy.deepcopy(self.net) if o.ema else self.net
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=o.lr)
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=o.step_size, gamma=o.gamma
        )
        self.epoch, self.best, self.history, self.steps = 0, math.inf, [], 0

    # -- steps ------------------------------------------------------------------------------

    def losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        inputs = (batch[k] for k in NETWORK_INPUTS)
        s, sdot = self.net(*inputs, loop=batch.get("buffer_loop"))
        s_last = batch["s_buffer"][:, -1]
        l_pos, l_vel = data_losses(s, sdot, batch["s"], batch["sdot"], self.weights.data, s_last)
        terms = {"pos": l_pos, "vel": l_vel}
        w = self.weights
        if w.fk or w.dk:
            physics_batch = {k: batch[k].cpu() for k in PhysicsLoss.keys}
            window = None
            if w.physics_weighting == "relative":
                window = relative_weights(batch["s"], s_last).cpu()
            l_fk, l_dk = self.physics(
                physics_batch, s.cpu(), sdot.cpu(), fk=bool(w.fk), dk=bool(w.dk), window=window
            )
            terms["fk"], terms["dk"] = l_fk.to(s), l_dk.to(s)
        terms["total"] = sum(getattr(w, k) * v for k, v in terms.items())
        return terms

    def step(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        self.optimizer.zero_grad(set_to_none=True)
        terms = self.losses(batch)
        terms["total"].backward()
        self.optimizer.step()
        if self.average is not self.net:
            # The mean of all steps' weights until it spans as many steps as the decay does,
            # so a short run's average does not keep its random initial weights.
            decay = min(self.config.optim.ema, self.steps / (self.steps + 1))
            with torch.no_grad():
                for averaged, trained in zip(
                    self.average.parameters(), self.net.parameters(), strict=True
                ):
                    averaged.lerp_(trained, 1 - decay)
        self.steps += 1
        return {k: float(v.detach()) for k, v in terms.items()}

    def train_epoch(self) -> dict[str, float]:
        self.net.train()
        o = self.config.optim
        # The order is a function of (seed, epoch) alone, so a resumed run sees the same batches.
        generator = torch.Generator().manual_seed(self.config.run.seed * 100_003 + self.epoch)
        order = torch.randperm(len(self.train_set), generator=generator)
        batches = order.split(o.batch_size)
        if o.max_steps_per_epoch:
            batches = batches[: o.max_steps_per_epoch]
        sums: dict[str, float] = {}
        bar = tqdm(
            batches,
            desc=f"epoch {self.epoch + 1}/{o.epochs}",
            disable=not self.progress,
            leave=False,
        )
        d = self.config.data
        for i, index in enumerate(bar, 1):
            batch = self.train_set[index]
            if "s_buffer_loop" in batch:
                batch = mix_loop_buffers(batch, d.closed_loop_fraction, generator)
            if d.still_fraction:
                batch = freeze_windows(batch, d.still_fraction, generator, self.still_postures)
            if d.buffer_noise or d.buffer_noise_sdot:
                batch = perturb_buffers(batch, d, generator)
            terms = self.step(to_device(batch, self.device))
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            bar.set_postfix({k: f"{sums[k] / i:.4g}" for k in ("total", *TERMS) if k in sums})
        return {k: v / len(batches) for k, v in sums.items()}

    def roll_out(self) -> None:
        """Before an epoch from ``closed_loop_from`` on: the training sequences in closed loop
        with the current network, their buffers for :func:`mix_loop_buffers`."""
        d = self.config.data
        if not (d.closed_loop_fraction and self.config.model.use_buffer):
            return  # off, or a network that reads no buffer
        if self.epoch + 1 < d.closed_loop_from:
            return
        t0 = time.perf_counter()
        self.average.eval()
        s, sdot = closed_loop_states(self.average, self.train_set, d.closed_loop_mode)
        self.train_set.set_loop_buffers(s, sdot)
        truth = self.train_set.frames("s")
        print(
            f"closed loop ({d.closed_loop_mode}) over {len(self.train_set.records)} training "
            f"sequences: {time.perf_counter() - t0:.0f}s, buffer pMAE "
            f"{math.degrees(float((s - truth).abs().mean())):.2f} deg",
            file=sys.stderr,
        )

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        self.average.eval()
        sums, count, abs30 = {"pos": 0.0, "vel": 0.0}, 0, 0.0
        step = min(29, self.config.data.horizon - 1)
        for index in torch.arange(len(self.val_set)).split(512):
            batch = to_device(self.val_set[index], self.device)
            s, sdot = self.average(*(batch[k] for k in NETWORK_INPUTS))
            l_pos, l_vel = data_losses(
                s, sdot, batch["s"], batch["sdot"], self.weights.data, batch["s_buffer"][:, -1]
            )
            sums["pos"] += float(l_pos) * len(index)
            sums["vel"] += float(l_vel) * len(index)
            abs30 += float((s[:, step] - batch["s"][:, step]).abs().mean()) * len(index)
            count += len(index)
        out = {k: v / count for k, v in sums.items()}
        out["pMAE30_deg"] = math.degrees(abs30 / count)
        return out

    # -- checkpoints ------------------------------------------------------------------------

    def checkpoint(self) -> dict:
        return {
            **describe(self.config, self.train_set, self.folders),
            "epoch": self.epoch,
            "steps": self.steps,
            "weights": self.average.state_dict(),
            **({"trained_weights": self.net.state_dict()} if self.average is not self.net else {}),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "best": self.best,
            "history": self.history,
        }

    def save(self, name: str) -> None:
        save_checkpoint(self.out / name, self.checkpoint())

    def resume(self) -> None:
        path = self.out / "last.pt"
        if not path.is_file():
            raise InputError(f"--resume: no checkpoint {path}")
        state = read_checkpoint(path, self.device)
        if state["config"] != self.config.as_dict():
            raise InputError(f"--resume: {path} was trained with another configuration")
        self.average.load_state_dict(state["weights"])
        self.net.load_state_dict(state.get("trained_weights", state["weights"]))
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.epoch, self.best, self.history = state["epoch"], state["best"], list(state["history"])
        self.steps = state.get("steps", 0)

    # -- the run ----------------------------------------------------------------------------

    def write_logs(self) -> None:
        with open(self.out / "metrics.jsonl", "w") as f:
            for record in self.history:
                f.write(json.dumps(record) + "\n")
        plot_history(self.history, self.out / "loss_curve.png")

    def run(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        o = self.config.optim
        print(
            f"training on {self.device}: {len(self.train_set)} windows of "
            f"{len(self.train_set.subjects)} subjects, validating on {len(self.val_set)}; "
            f"output {self.out}",
            file=sys.stderr,
        )
        while self.epoch < o.epochs:
            t0 = time.perf_counter()
            self.roll_out()
            train = self.train_epoch()
            self.scheduler.step()
            val = self.validate()
            self.epoch += 1
            record = {
                "epoch": self.epoch,
                "lr": self.optimizer.param_groups[0]["lr"],
                "seconds": round(time.perf_counter() - t0, 2),
                "train": train,
                "val": val,
            }
            self.history.append(record)
            improved = val["pMAE30_deg"] < self.best
            if improved:
                self.best = val["pMAE30_deg"]
            self.save("last.pt")
            if improved:
                self.save("best.pt")
            self.write_logs()
            terms = " ".join(f"{k}={train[k]:.4g}" for k in ("total", *TERMS) if k in train)
            print(
                f"epoch {self.epoch}/{o.epochs} {record['seconds']:.0f}s  train {terms}  "
                f"val pMAE@30 {val['pMAE30_deg']:.2f} deg{' *' if improved else ''}",
                file=sys.stderr,
            )


def plot_history(history: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in history]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for k in ("total", *TERMS):
        if k in history[0]["train"]:
            ax.semilogy(epochs, [r["train"][k] for r in history], marker="o", label=f"train {k}")
    for k in ("pos", "vel"):
        ax.semilogy(epochs, [r["val"][k] for r in history], "--", marker="x", label=f"val {k}")
    bx.plot(epochs, [r["val"]["pMAE30_deg"] for r in history], marker="o")
    ax.set_xlabel("epoch")
    ax.set_title("loss terms")
    ax.legend(fontsize=8)
    bx.set_xlabel("epoch")
    bx.set_ylabel("deg")
    bx.set_title("validation pMAE at t = 30")
    for a in (ax, bx):
        a.grid(alpha=0.3)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pinkp.train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config", default=None, help="TOML file or a name in configs/ (default: quick)"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="run folder (default: runs/<config name>)"
    )
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        config = Config.load(args.config)
        name = Path(args.config).stem if args.config else "quick"
        trainer = Trainer(config, args.out or Path("runs") / name, progress=not args.no_progress)
        if args.resume:
            trainer.resume()
        trainer.run()
    except (PinkpError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
