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

Under ``torchrun --nproc_per_node N [--nnodes M ...] -m pinkp.train ...`` it trains with
``DistributedDataParallel`` (:mod:`pinkp.distributed`): every rank its part of each global
batch, the gradients averaged, the closed-loop rollouts and the validation split over the
ranks; rank 0 alone writes the outputs. A checkpoint of any number of processes resumes with
any other.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from tqdm import tqdm

from pinkp.augment import StillPostures, freeze_windows, mix_loop_buffers, perturb_buffers
from pinkp.body import LOSS_LINKS, PAPER_JOINTS
from pinkp.checkpoint import describe, read_checkpoint, save_checkpoint
from pinkp.closed_loop import closed_loop_buffers, concatenate_buffers
from pinkp.config import Config
from pinkp.dataset.windows import NETWORK_INPUTS, WindowDataset, urdf_hashes
from pinkp.device import pick_device, to_device
from pinkp.distributed import (
    DEFAULT_TIMEOUT,
    Part,
    World,
    rank_device,
    set_threads,
    share,
    start,
    stop,
    world_from_env,
)
from pinkp.errors import InputError, PinkpError
from pinkp.losses import LossWeights, PhysicsLoss, data_losses, movement_weights, relative_weights
from pinkp.nets import build_network
from pinkp.normalization import held_posture
from pinkp.synth.generate import ensure_default_dataset

TERMS = ("pos", "vel", "fk", "dk")
#: Windows per validation chunk; chunks go to the ranks in turn, so each chunk's numbers (and
#: the validation) do not depend on how many processes there are.
VALIDATION_CHUNK = 512
#: Steps between updates of the progress bar's loss terms.
PROGRESS_EVERY = 10


def dataset_folders(config: Config) -> tuple[Path, ...]:
    """The config's dataset folders (relative paths from the working directory; an empty
    entry is the default synthetic dataset), or the default synthetic dataset."""
    d = config.data
    if d.folders:
        return tuple(Path(f) if f else ensure_default_dataset() for f in d.folders)
    return (Path(d.folder),) if d.folder else (ensure_default_dataset(),)


def physics_kinematics(name: str, device: torch.device) -> str:
    """``[loss] kinematics`` resolved for ``device``: ``auto`` is the torch implementation on
    CUDA (no host round trip per step) and the fused Rust pass on the CPU (the faster there:
    docs/benchmarks.md)."""
    if name == "auto":
        return "torch" if device.type == "cuda" else "rust"
    return name


def comparable(config: dict) -> dict:
    """A configuration without what does not change what is trained (the device), for
    ``--resume``'s check that a run goes on with its own configuration."""
    return {**config, "run": {k: v for k, v in config["run"].items() if k != "device"}}


#: The most training windows ``[data] folder_weights`` draws from (2^24).
MAX_WEIGHTED_WINDOWS = 1 << 24


def epoch_order(
    windows: WindowDataset, folder_weights: Sequence[float], generator: torch.Generator
) -> torch.Tensor:
    """The window indices of one epoch, as many as there are windows: a shuffled order of all
    of them, or with ``folder_weights`` (``[data]``, one per dataset) draws with replacement,
    each window with a probability in proportion to its dataset's weight."""
    if not folder_weights:
        return torch.randperm(len(windows), generator=generator)
    if len(windows) > MAX_WEIGHTED_WINDOWS:  # torch.multinomial's limit on categories
        raise InputError(
            f"[data] folder_weights draws from at most {MAX_WEIGHTED_WINDOWS} training windows, "
            f"this run has {len(windows)}: raise [data] stride or leave the weights out"
        )
    weight = torch.tensor(folder_weights, dtype=torch.float64)[windows.window_folders]
    return torch.multinomial(weight, len(windows), replacement=True, generator=generator)


class Trainer:
    """One training run: data, network, losses, optimiser, and its output folder.

    ``world``: the processes of a distributed run (:mod:`pinkp.distributed`; their process
    group started); this one's rank trains its part of every batch, and only rank 0 writes
    the outputs and shows progress."""

    def __init__(
        self, config: Config, out: Path, progress: bool = True, world: World | None = None
    ):
        self.world = world or World()
        self.config, self.out = config, Path(out)
        self.progress = progress and self.world.main
        torch.manual_seed(config.run.seed)
        self.device = rank_device(self.world, pick_device(config.run.device))
        d = config.data
        common = dict(
            joints=PAPER_JOINTS,
            links=LOSS_LINKS,
            window=d.window,
            horizon=d.horizon,
            lazy=d.lazy,
            progress=self.progress,
        )
        # What writes files (the default dataset, its statistics, a lazy cache) runs once per
        # machine; the other ranks then read it.
        with self.world.local_first():
            self.folders = dataset_folders(config)
            self.train_set = WindowDataset(self.folders, "train", stride=d.stride, **common)
            self.val_set = WindowDataset(self.folders, "val", stride=d.eval_stride, **common)
            self.train_set.statistics  # noqa: B018 (computed and written here if missing)
        self.net = build_network(
            config, PAPER_JOINTS, self.train_set.normalization, len(self.train_set.imu_links)
        )
        self.net.to(self.device)
        self.net.held_joints = held_posture(self.train_set.statistics, PAPER_JOINTS)
        self.net.refine_context = config.data.refine_context
        loss = {k: v for k, v in vars(config.loss).items() if k != "kinematics"}
        self.weights = LossWeights(**loss)
        self.kinematics = physics_kinematics(config.loss.kinematics, self.device)
        self.physics = PhysicsLoss.for_dataset(self.train_set, kinematics=self.kinematics)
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
        # What the steps run: the network itself, or its DDP wrapper, which averages the
        # gradients over the ranks during backward (and starts every rank from rank 0's
        # weights).
        self.model: torch.nn.Module = self.net
        if self.world.distributed:
            ids = [self.device.index] if self.device.type == "cuda" else None
            # The buffers (normalisation statistics) are the same on every rank and never
            # change: no broadcast of them before every forward.
            self.model = torch.nn.parallel.DistributedDataParallel(
                self.net, device_ids=ids, forward_sync_buffers=False
            )
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=o.lr)
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=o.step_size, gamma=o.gamma
        )
        self.epoch, self.best, self.history, self.steps = 0, math.inf, [], 0
        #: The closed-loop buffers of each training sequence, from its last rollout.
        self._loop_runs: dict[int, tuple] = {}

    # -- steps ------------------------------------------------------------------------------

    def log(self, message: str) -> None:
        """A line on stderr, from rank 0 only."""
        if self.world.main:
            print(message, file=sys.stderr)

    def losses(
        self, batch: dict[str, torch.Tensor], part: Part | None = None
    ) -> dict[str, torch.Tensor]:
        """The loss terms of ``batch``, ``part`` of a global batch (all of it by default):
        each term scaled so that its average over the ranks is the term of the whole global
        batch (:func:`pinkp.distributed.share`; with the ``relative`` weights also normalised
        over the global batch, not the part)."""
        inputs = (batch[k] for k in NETWORK_INPUTS)
        s, sdot = self.model(*inputs, loop=batch.get("buffer_loop"))
        s_last = batch["s_buffer"][:, -1]
        l_pos, l_vel = data_losses(s, sdot, batch["s"], batch["sdot"], self.weights.data, s_last)
        terms = {"pos": l_pos, "vel": l_vel}
        w = self.weights
        factor, relative = 1.0, 1.0
        if part is not None and self.world.distributed:
            factor = share(part, self.world)
            if "relative" in (w.data, w.physics_weighting):
                movement = movement_weights(batch["s"], s_last)
                total = self.world.sum(movement.sum().reshape(1))
                relative = movement.mean() / (total / part.total)
        if w.fk or w.dk:
            # The Rust kinematics read host memory; the torch ones stay on the device.
            host = self.kinematics == "rust"

            def there(x: torch.Tensor) -> torch.Tensor:
                return x.cpu() if host else x

            physics_batch = {k: there(batch[k]) for k in PhysicsLoss.keys}
            window = None
            if w.physics_weighting == "relative":
                window = there(relative_weights(batch["s"], s_last))
            l_fk, l_dk = self.physics(
                physics_batch,
                there(s),
                there(sdot),
                fk=bool(w.fk),
                dk=bool(w.dk),
                window=window,
            )
            terms["fk"], terms["dk"] = l_fk.to(s), l_dk.to(s)
        for k in terms:
            weighting = w.data if k in ("pos", "vel") else w.physics_weighting
            terms[k] = terms[k] * (factor * (relative if weighting == "relative" else 1.0))
        terms["total"] = sum(getattr(w, k) * v for k, v in terms.items())
        return terms

    def step(self, batch: dict[str, torch.Tensor], part: Part | None = None) -> dict[str, float]:
        """One optimiser step on ``batch`` (``part`` of the global batch, for a distributed
        run); the terms as :meth:`losses` gives them."""
        return {k: float(v) for k, v in self._step(batch, part).items()}

    def _step(
        self, batch: dict[str, torch.Tensor], part: Part | None = None
    ) -> dict[str, torch.Tensor]:
        """:meth:`step`, its terms left on the device (read back once in a while, not each
        step: on a GPU each read waits for the step to finish)."""
        self.optimizer.zero_grad(set_to_none=True)
        terms = self.losses(batch, part)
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
        return {k: v.detach() for k, v in terms.items()}

    def train_batch(
        self, index: torch.Tensor, generator: torch.Generator
    ) -> dict[str, torch.Tensor]:
        """One step on the global batch ``index`` (window indices): this rank reads its part
        of it, augments it with the draws of the whole batch (:mod:`pinkp.augment`) and
        steps."""
        part = self.world.part(len(index))
        batch = self.train_set[index[part.rows]]
        d = self.config.data
        if "s_buffer_loop" in batch:
            batch = mix_loop_buffers(batch, d.closed_loop_fraction, generator, part)
        if d.still_fraction:
            batch = freeze_windows(batch, d.still_fraction, generator, self.still_postures, part)
        if d.buffer_noise or d.buffer_noise_sdot:
            batch = perturb_buffers(batch, d, generator, part)
        return self._step(to_device(batch, self.device), part)

    def train_epoch(self) -> dict[str, float]:
        self.net.train()
        o = self.config.optim
        # The order is a function of (seed, epoch) alone, so a resumed run sees the same
        # batches, with any number of processes.
        generator = torch.Generator().manual_seed(self.config.run.seed * 100_003 + self.epoch)
        order = epoch_order(self.train_set, self.config.data.folder_weights, generator)
        batches = order.split(o.batch_size)
        if self.world.distributed and len(batches[-1]) < self.world.size:
            batches = batches[:-1]  # a last batch too small to give every rank a window
        if o.max_steps_per_epoch:
            batches = batches[: o.max_steps_per_epoch]
        sums: dict[str, float] = {}
        bar = tqdm(
            batches,
            desc=f"epoch {self.epoch + 1}/{o.epochs}",
            disable=not self.progress,
            leave=False,
        )
        for i, index in enumerate(bar, 1):
            terms = self.train_batch(index, generator)
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v.double()
            if self.progress and (i % PROGRESS_EVERY == 0 or i == len(batches)):
                shown = ("total", *TERMS)
                bar.set_postfix({k: f"{float(sums[k]) / i:.4g}" for k in shown if k in sums})
        # Each rank's terms are scaled to average, over the ranks, to the global batch's.
        keys = list(sums)
        total = self.world.sum(torch.stack([sums[k].cpu() for k in keys]))
        steps = len(batches) * self.world.size
        return {k: float(v) / steps for k, v in zip(keys, total, strict=True)}

    def roll_out(self) -> None:
        """Before an epoch from ``closed_loop_from`` on: the training sequences in closed loop
        with the current network, their buffers for :func:`mix_loop_buffers`; with
        ``closed_loop_period`` P > 1, the sequences ``i`` with ``i % P`` equal to the epoch's
        turn (all of them at the run's first rollout), the others keeping theirs."""
        d = self.config.data
        if not (d.closed_loop_fraction and self.config.model.use_buffer):
            return  # off, or a network that reads no buffer
        if self.epoch + 1 < d.closed_loop_from:
            return
        t0 = time.perf_counter()
        self.average.eval()
        count, ranks = len(self.train_set.records), self.world.size
        turn = (self.epoch + 1 - d.closed_loop_from) % d.closed_loop_period
        due = [i for i in range(count) if not self._loop_runs or i % d.closed_loop_period == turn]
        # The due sequences go to the ranks in turn; every rank then holds all of their buffers.
        mine = due[self.world.rank :: ranks]
        runs = closed_loop_buffers(self.average, self.train_set, d.closed_loop_mode, mine)
        parts = self.world.gather(runs)
        for j, i in enumerate(due):
            self._loop_runs[i] = parts[j % ranks][j // ranks]
        s, sdot = concatenate_buffers([self._loop_runs[i] for i in range(count)])
        self.train_set.set_loop_buffers(s, sdot)
        truth = self.train_set.frames("s")
        self.log(
            f"closed loop ({d.closed_loop_mode}) over {len(due)} of {count} training sequences: "
            f"{time.perf_counter() - t0:.0f}s, buffer pMAE "
            f"{math.degrees(float((s - truth).abs().mean())):.2f} deg"
        )

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        self.average.eval()
        sums, count, abs30 = {"pos": 0.0, "vel": 0.0}, 0, 0.0
        step = min(29, self.config.data.horizon - 1)
        chunks = torch.arange(len(self.val_set)).split(VALIDATION_CHUNK)
        for index in chunks[self.world.rank :: self.world.size]:
            batch = to_device(self.val_set[index], self.device)
            s, sdot = self.average(*(batch[k] for k in NETWORK_INPUTS))
            l_pos, l_vel = data_losses(
                s, sdot, batch["s"], batch["sdot"], self.weights.data, batch["s_buffer"][:, -1]
            )
            sums["pos"] += float(l_pos) * len(index)
            sums["vel"] += float(l_vel) * len(index)
            abs30 += float((s[:, step] - batch["s"][:, step]).abs().mean()) * len(index)
            count += len(index)
        total = self.world.sum(
            torch.tensor([sums["pos"], sums["vel"], abs30, count], dtype=torch.float64)
        )
        sums["pos"], sums["vel"], abs30, count = (float(v) for v in total)
        out = {k: v / count for k, v in sums.items()}
        out["pMAE30_deg"] = math.degrees(abs30 / count)
        return out

    # -- checkpoints ------------------------------------------------------------------------

    def checkpoint(self) -> dict:
        return {
            **describe(self.config, self.train_set, self.folders, urdf_hashes(self.folders)),
            "epoch": self.epoch,
            "steps": self.steps,
            "weights": self.average.state_dict(),
            **({"trained_weights": self.net.state_dict()} if self.average is not self.net else {}),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "best": self.best,
            "history": self.history,
        }

    def save(self, name: str, resumable: bool = False) -> None:
        """Writes the checkpoint ``name`` (rank 0 only); ``resumable``: with what ``--resume``
        needs beyond the weights, the closed-loop buffers of the sequences' last rollouts
        when they take turns (``closed_loop_period`` > 1: a resumed run could not remake the
        older ones; float32, as the windows read them)."""
        if not self.world.main:
            return
        state = self.checkpoint()
        if resumable and self._loop_runs and self.config.data.closed_loop_period > 1:
            state["loop_buffers"] = [
                [torch.as_tensor(a, dtype=torch.float32) for a in self._loop_runs[i]]
                for i in range(len(self._loop_runs))
            ]
        save_checkpoint(self.out / name, state)

    def resume(self) -> None:
        path = self.out / "last.pt"
        if not path.is_file():
            raise InputError(f"--resume: no checkpoint {path}")
        state = read_checkpoint(path, self.device)
        if comparable(state["config"]) != comparable(self.config.as_dict()):
            raise InputError(f"--resume: {path} was trained with another configuration")
        self.average.load_state_dict(state["weights"])
        self.net.load_state_dict(state.get("trained_weights", state["weights"]))
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.epoch, self.best, self.history = state["epoch"], state["best"], list(state["history"])
        self.steps = state.get("steps", 0)
        buffers = [[a.cpu().numpy() for a in run] for run in state.get("loop_buffers", [])]
        self._loop_runs = {i: (s, sdot) for i, (s, sdot) in enumerate(buffers)}

    # -- the run ----------------------------------------------------------------------------

    def write_logs(self) -> None:
        if not self.world.main:
            return
        with open(self.out / "metrics.jsonl", "w") as f:
            for record in self.history:
                f.write(json.dumps(record) + "\n")
        plot_history(self.history, self.out / "loss_curve.png")

    def run(self) -> None:
        if self.world.main:
            self.out.mkdir(parents=True, exist_ok=True)
        o = self.config.optim
        ranks = f" x {self.world.size} processes" if self.world.distributed else ""
        self.log(
            f"training on {self.device}{ranks}: {len(self.train_set)} windows of "
            f"{len(self.train_set.subjects)} subjects, validating on {len(self.val_set)}; "
            f"output {self.out}"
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
                "processes": self.world.size,
                "train": train,
                "val": val,
            }
            self.history.append(record)
            improved = val["pMAE30_deg"] < self.best
            if improved:
                self.best = val["pMAE30_deg"]
            self.save("last.pt", resumable=True)
            if improved:
                self.save("best.pt")
            self.write_logs()
            terms = " ".join(f"{k}={train[k]:.4g}" for k in ("total", *TERMS) if k in train)
            self.log(
                f"epoch {self.epoch}/{o.epochs} {record['seconds']:.0f}s  train {terms}  "
                f"val pMAE@30 {val['pMAE30_deg']:.2f} deg{' *' if improved else ''}"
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


def lost_contact(error: BaseException) -> bool:
    """Whether ``error`` says that a collective failed because another rank is gone or stuck:
    a ``torch.distributed`` error, or gloo's and nccl's own (a plain ``RuntimeError``)."""
    if isinstance(error, torch.distributed.DistError):
        return True
    text = str(error)
    return any(k in text for k in ("gloo", "nccl", "NCCL", "Timed out", "Connection"))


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
    parser.add_argument(
        "--device", choices=("auto", "cpu", "cuda"), help="overrides the config's [run] device"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT,
        help="under torchrun: seconds a rank waits for the others before it stops with an "
        f"error (default {DEFAULT_TIMEOUT:.0f})",
    )
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    world = World()
    try:
        world = world_from_env()
        set_threads(world)  # before the first kinematics call starts rayon's pool
        config = Config.load(args.config)
        if args.device:
            config.run.device = args.device
        start(world, rank_device(world, pick_device(config.run.device)), args.timeout)
        name = Path(args.config).stem if args.config else "quick"
        out = args.out or Path("runs") / name
        trainer = Trainer(config, out, progress=not args.no_progress, world=world)
        if args.resume:
            trainer.resume()
        trainer.run()
    except (PinkpError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (torch.distributed.DistError, RuntimeError) as e:
        if not (world.distributed and lost_contact(e)):
            raise
        print(
            f"error: rank {world.rank} of {world.size}: the other processes stopped "
            f"answering (a rank died, or hung for more than --timeout {args.timeout:.0f} s): "
            f"{str(e).splitlines()[0] if str(e) else type(e).__name__}",
            file=sys.stderr,
        )
        return 3
    finally:
        stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
