"""Training-time augmentation of window batches: buffers perturbed as the closed loop perturbs
them, buffers read from the closed loop itself, and windows of the person standing still (in
the recorded posture or one near it).

Each is a function of a ``torch.Generator`` seeded from the run's seed, epoch and batch, so a
resumed run sees the same augmentation as an uninterrupted one (docs/training.md). Each draws
its random numbers for the whole global batch, whichever ``part`` of it
(:class:`pinkp.distributed.Part`) the process holds, so that every rank of a distributed run
keeps its generator in step with the others and augments its rows as one process would."""

from __future__ import annotations

import numpy as np
import torch

from pinkp.body import sensor_frame
from pinkp.config import DataConfig
from pinkp.dataset.windows import PHYSICS_KEYS, WindowDataset
from pinkp.distributed import Part
from pinkp.errors import InputError


def _part(batch: dict[str, torch.Tensor], part: Part | None) -> Part:
    """The rows of the global batch that ``batch`` holds (all of it without a ``part``)."""
    b = len(batch["s_buffer"])
    if part is None:
        return Part.whole(b)
    if part.size != b:
        raise InputError(f"a part of {part.size} rows, but the batch holds {b}")
    return part


def perturb_buffers(
    batch: dict[str, torch.Tensor],
    data: DataConfig,
    generator: torch.Generator,
    part: Part | None = None,
) -> dict[str, torch.Tensor]:
    """``batch`` with the buffers of a ``data.buffer_noise_fraction`` of its windows perturbed:
    per window and joint, ``s`` gets an offset and a drift that grows linearly to the newest
    state (each ``N(0, buffer_noise)``; the closed loop's error is largest there), ``ṡ`` an
    offset ``N(0, buffer_noise_sdot)``. The perturbed windows count as the closed loop
    (``buffer_loop``, for a network told its buffer's source). The generator makes it a
    function of the seed, the epoch and the batch, so a resumed run sees the same
    perturbations."""
    s, sdot = batch["s_buffer"], batch["sdot_buffer"]
    _, m, n = s.shape
    part = _part(batch, part)
    b, rows = part.total, part.rows
    pick = (torch.rand(b, 1, 1, generator=generator)[rows] < data.buffer_noise_fraction).to(s)
    offset, drift, velocity = (torch.randn(b, 1, n, generator=generator)[rows] for _ in range(3))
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
    batch: dict[str, torch.Tensor],
    fraction: float,
    generator: torch.Generator,
    part: Part | None = None,
) -> dict[str, torch.Tensor]:
    """``batch`` with a ``fraction`` of its windows reading their buffers from the closed
    loop (``s_buffer_loop``, ``sdot_buffer_loop``) instead of the ground truth, flagged in
    ``buffer_loop``; the loop buffers are dropped."""
    mixed = {k: v for k, v in batch.items() if not k.endswith("_buffer_loop")}
    part = _part(batch, part)
    pick = torch.rand(part.total, 1, 1, generator=generator)[part.rows] < fraction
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
        self,
        frozen: dict[str, torch.Tensor],
        pick: torch.Tensor,
        generator: torch.Generator,
        picked: torch.Tensor | None = None,
        part: Part | None = None,
    ) -> None:
        """Moves the windows ``pick`` of ``frozen`` (held by :func:`freeze_windows`) in place;
        ``picked``: the picks of the whole global batch, of which ``frozen`` holds ``part``
        (default: ``pick``, all of it)."""
        part = _part(frozen, part)
        picked = pick if picked is None else picked
        rows = pick.nonzero().squeeze(1)
        old = frozen["s"][rows, 0].double()
        # Drawn for every pick of the global batch; this part's rows take theirs.
        drawn = torch.randn(
            (int(picked.sum()), old.shape[-1]), generator=generator, dtype=torch.float64
        )
        offset = torch.zeros(part.total, old.shape[-1], dtype=torch.float64)
        offset[picked] = drawn
        offset = offset[part.rows][pick] * self.std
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
    part: Part | None = None,
) -> dict[str, torch.Tensor]:
    """``batch`` with a ``fraction`` of its windows replaced by the person at rest in the
    posture of the window's current frame (the first future step), or, with ``postures``,
    in one near it (:class:`StillPostures`): IMU orientations and joint positions held, free
    accelerations and every rate zero, past and future alike, the buffer ground truth. The
    synthetic person is hardly ever perfectly still, least of all in the postures it passes
    through while moving (a knee bent by 25 deg, an arm held out sideways); real people stop
    in any of them, and without such windows the network predicts motion from the posture
    alone. A function of the generator, as :func:`perturb_buffers`."""
    part = _part(batch, part)
    picked = torch.rand(part.total, generator=generator) < fraction
    pick = picked[part.rows]
    if not bool(picked.any()):
        return batch
    if not bool(pick.any()):  # picks elsewhere in the global batch: their draws are taken
        if postures is not None:
            postures(batch, pick, generator, picked, part)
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
        postures(frozen, pick, generator, picked, part)
    return frozen
