"""Run configuration: TOML files, one table per section; ``configs/`` (shipped with the package,
:mod:`pinkp.resources`) holds the named ones, ``quick.toml`` the default. Unknown keys are
errors, so a typo never silently trains with a default."""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from pinkp.errors import InputError
from pinkp.resources import resource

#: The implementations of the physics losses' kinematics (``[loss] kinematics``).
KINEMATICS = ("auto", "rust", "torch")


def read_toml(path: str | Path, what: str, label: str | None = None) -> dict:
    """The TOML file ``path`` as a dict; :class:`~pinkp.errors.InputError` naming the file
    (``label``, default the path) and ``what`` it is when it is missing, unreadable or not
    valid TOML. Every TOML input of the project (run configurations, IMU mappings, sensor maps,
    joint maps) is read through it."""
    path = Path(path)
    label = label or str(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{label}: no such file (the {what})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{label}: cannot read the {what} ({err})") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{label}: not valid TOML, the {what} ({err})") from None


@dataclass
class DataConfig:
    """``folder`` or ``folders`` (several datasets in one run; not both); both empty: the
    default synthetic dataset. Relative paths are from the working directory.

    ``buffer_noise`` (rad) and ``buffer_noise_sdot`` (rad/s): during training, a
    ``buffer_noise_fraction`` of the windows get their joint-state buffer perturbed (a random
    offset plus a random drift per joint, :func:`pinkp.augment.perturb_buffers`) while the targets
    stay true, so the network learns to correct a buffer that is not ground truth, as in the
    closed loop where it holds the network's own first steps (defaults: the quick config's;
    0 turns it off, as configs/paper.toml does).

    ``closed_loop_fraction``: from epoch ``closed_loop_from`` (1-based) on, before each epoch
    the network runs every training sequence in closed loop (``closed_loop_mode``:
    ``refined`` as :class:`pinkp.runtime.Stream` runs, against the IMUs' angular velocities
    and orientations, ``refined_paper`` against the angular velocities alone, ``predicted``,
    or ``clik``, the buffer of closed-loop inverse kinematics on the IMUs;
    :func:`pinkp.closed_loop.closed_loop_states`), and this fraction of the windows
    reads its buffer from that loop instead of the ground truth, the targets staying true: the
    network is trained on the states its own loop feeds it (DAgger-style), not only on
    synthetic perturbations. 0 turns it off. ``closed_loop_period``: each sequence is rolled
    out again every this many epochs, in turn (with 2, half of them before each epoch; the
    others keep the buffers of their last rollout, one epoch older): the rollout's cost per
    epoch over the period, at buffers at most that many epochs old. The first rollout of a run
    covers every sequence (``last.pt`` keeps the buffers for ``--resume``); 1 rolls out all of
    them every epoch.

    ``refine_context``: every refinement of this network's closed loop (the training's
    rollouts, ``evaluate``'s, :class:`pinkp.runtime.Stream`) solves the joints it does not
    predict that move a refinement link (the spine, the shoulder girdles, the elbows' and
    knees' third axes) from their mean posture with the predicted ones, instead of holding
    them there (:func:`pinkp.kinematics.refinement_model`'s ``context_links``), so the
    measured orientations and angular velocities of the forearms and lower legs need not be
    explained by the predicted joints alone. Off by default: on the validation splits it
    helps real recordings' current-state estimate a little and costs the synthetic subjects'
    loop at t = 30 more (docs/results.md, "Context joints").

    ``still_fraction``: this fraction of the training windows shows the person frozen in the
    posture of the window's current frame, past and future (:func:`pinkp.augment.freeze_windows`):
    a window without motion most likely goes on without it, whatever the posture. 0 turns it
    off. ``still_posture_spread``: each frozen window's posture is moved by a normal draw of
    this many training standard deviations per predicted joint (:class:`pinkp.augment.
    StillPostures`), so the person is still in postures the data never stands in too; 0 holds
    the recorded posture.

    ``folder_weights``: one weight per dataset of ``folders`` (or one for ``folder``), each
    ``> 0``: an epoch draws its windows with replacement, each window with a probability in
    proportion to its dataset's weight (as many draws as there are windows), so a small
    dataset — a few real recordings beside a large synthetic one — is seen more often than its
    share of the windows; empty (the default): every window once per epoch, in a shuffled
    order.

    ``lazy``: read the windows from the dataset's files on demand (:mod:`pinkp.dataset.lazy`)
    instead of holding every frame in memory: for datasets larger than memory; the same
    windows, batches and shuffling for a seed as the in-memory default."""

    folder: str = ""
    folders: list[str] = field(default_factory=list)
    window: int = 10
    horizon: int = 60
    stride: int = 2
    eval_stride: int = 15
    buffer_noise: float = 0.1
    buffer_noise_sdot: float = 0.5
    buffer_noise_fraction: float = 0.5
    closed_loop_fraction: float = 0.5
    closed_loop_mode: str = "refined"
    closed_loop_from: int = 2
    closed_loop_period: int = 2
    refine_context: bool = False
    still_fraction: float = 0.1
    still_posture_spread: float = 0.5
    folder_weights: list[float] = field(default_factory=list)
    lazy: bool = False


@dataclass
class ModelConfig:
    """``kind``: ``pinkp`` (the paper's network: ``hidden``, ``trunk``) or one of the learned
    baselines ``lstm``, ``tcn``, ``tip`` (:mod:`pinkp.nets.sequence`: ``width``, ``layers``
    — 0 for the kind's default: 2, 4, 2 — and, for ``tip``, ``heads``). ``use_buffer = false``
    is the ablation without the joint-state buffer. ``buffer_source`` (``pinkp`` with the
    buffer only, as ``hidden`` and ``trunk`` are): the network is told whether its buffer is
    ground truth or its own closed loop (:mod:`pinkp.nets.base`); the windows trained on a
    perturbed or closed-loop buffer count as the loop. ``motion_gate`` (``pinkp`` with the buffer
    only): a per-joint gate scales the predicted offsets (:mod:`pinkp.nets.pinkp`).
    ``residual`` (``pinkp``): with the buffer, ``s`` is predicted as an offset from the last
    buffered state (the paper's); ``false`` predicts it from the training mean, as without the
    buffer, so that the buffer is one more input the network may weigh, not the origin every
    prediction starts from (in the closed loop an origin carrying the loop's own error); no
    motion gate then. ``buffer_reader`` (``pinkp`` with the buffer): ``dense`` (the paper's
    time-flattened dense blocks) or ``gru`` (a GRU over the buffered steps; runs in torch at run
    time, :mod:`pinkp.nets.pinkp`)."""

    kind: str = "pinkp"
    hidden: int = 256
    trunk: int = 512
    width: int = 256
    layers: int = 0
    heads: int = 4
    use_buffer: bool = True
    buffer_source: bool = True
    motion_gate: bool = False
    residual: bool = False
    buffer_reader: str = "dense"


@dataclass
class LossConfig:
    """λ1..λ4 and how the terms weigh errors (:mod:`pinkp.losses`). ``kinematics``: which
    implementation computes the physics losses' kinematics: ``rust`` (the fused Rust pass on
    the CPU), ``torch`` (:mod:`pinkp.kinematics_torch`, on the training device, no host round
    trip), or ``auto`` (torch on CUDA, Rust on the CPU)."""

    pos: float = 1.0
    vel: float = 0.1
    fk: float = 1.0
    dk: float = 0.1
    data: str = "relative"  # relative | absolute | squared (the paper's): pinkp.losses.DATA_NORMS
    physics_weighting: str = "relative"  # or uniform (the paper's): pinkp.losses.PHYSICS_WEIGHTINGS
    kinematics: str = "auto"  # auto | rust | torch


@dataclass
class OptimConfig:
    epochs: int = 8
    batch_size: int = 256
    lr: float = 1e-3
    step_size: int = 3
    gamma: float = 0.5
    max_steps_per_epoch: int = 0  # 0: the whole training split each epoch
    ema: float = 0.998  # per-step decay of the weights' moving average (0: off; pinkp.train)


@dataclass
class RunConfig:
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda


@dataclass
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)

    @staticmethod
    def from_dict(d: dict) -> Config:
        sections = {f.name: f.type for f in fields(Config)}
        out = Config()
        for name, values in d.items():
            if name not in sections:
                raise InputError(
                    f"unknown config section [{name}] (sections: {', '.join(sections)})"
                )
            section = getattr(out, name)
            known = {f.name: f for f in fields(section)}
            for key, value in values.items():
                if key not in known:
                    raise InputError(f"unknown key {key!r} in [{name}] (keys: {', '.join(known)})")
                expected = type(getattr(section, key))
                if expected is float and isinstance(value, int) and not isinstance(value, bool):
                    value = float(value)
                if not isinstance(value, expected):
                    raise InputError(f"[{name}] {key} must be {expected.__name__}, got {value!r}")
                if key == "folder_weights":
                    if not all(
                        isinstance(v, int | float) and not isinstance(v, bool) for v in value
                    ):
                        raise InputError(f"[{name}] {key} must be a list of numbers, got {value!r}")
                    value = [float(v) for v in value]
                elif expected is list and not all(isinstance(v, str) for v in value):
                    raise InputError(f"[{name}] {key} must be a list of strings, got {value!r}")
                setattr(section, key, value)
        d = out.data
        if d.folder and d.folders:
            raise InputError("[data] folder and folders are mutually exclusive: use one")
        for key in ("buffer_noise_fraction", "closed_loop_fraction", "still_fraction"):
            if not 0.0 <= getattr(d, key) <= 1.0:
                raise InputError(f"[data] {key} must be in [0, 1], got {getattr(d, key)}")
        if d.folder_weights:
            count = len(d.folders) or 1
            if len(d.folder_weights) != count:
                raise InputError(
                    f"[data] folder_weights needs one weight per dataset ({count}), "
                    f"got {len(d.folder_weights)}"
                )
            if not all(math.isfinite(w) and w > 0 for w in d.folder_weights):
                raise InputError(
                    f"[data] folder_weights must be finite and > 0, got {d.folder_weights}"
                )
        if d.still_posture_spread < 0:
            raise InputError(
                f"[data] still_posture_spread must be >= 0, got {d.still_posture_spread}"
            )
        modes = ("predicted", "refined", "refined_paper", "clik")  # pinkp.closed_loop.MODES
        if d.closed_loop_mode not in modes:
            raise InputError(
                f"[data] closed_loop_mode must be one of {modes}, got {d.closed_loop_mode!r}"
            )
        if out.loss.kinematics not in KINEMATICS:
            raise InputError(
                f"[loss] kinematics must be one of {KINEMATICS}, got {out.loss.kinematics!r}"
            )
        for key in ("closed_loop_from", "closed_loop_period"):
            if not (isinstance(getattr(d, key), int) and getattr(d, key) >= 1):
                raise InputError(f"[data] {key} must be an integer >= 1, got {getattr(d, key)}")
        return out

    @staticmethod
    def load(path: str | Path | None) -> Config:
        """A TOML file, the name of a shipped configuration (``"paper"`` for
        ``configs/paper.toml``), or None for ``configs/quick.toml`` (whose values are also the
        defaults of these dataclasses)."""
        configs = resource("configs")
        path = Path(path) if path else configs / "quick.toml"
        if not path.exists() and (configs / f"{path}.toml").is_file():
            path = configs / f"{path}.toml"
        if not path.is_file():
            names = ", ".join(sorted(p.stem for p in configs.glob("*.toml")))
            raise InputError(f"no config file {path} (shipped configurations: {names})")
        return Config.from_dict(read_toml(path, "run configuration"))

    def as_dict(self) -> dict:
        return asdict(self)
