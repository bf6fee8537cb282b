"""Data-fit and physics-informed losses (docs/design.md §5), each averaged over the batch.

``L_pos = 1/(2K) Σ_t ||s̃_t - s_t||²`` and ``L_vel`` likewise (so ``L_data = L_pos + L_vel``;
with ``data = "absolute"`` the same sums of absolute errors, ``"relative"`` those weighed per
window by how little its truth moves, see :data:`DATA_NORMS`);
``L_FK = 1/(DK) Σ_i Σ_t (||F_p(q̃_t) - p_t||² + ||F_R(q̃_t) - R_t||²)`` with the rotation
difference taken on the flattened matrices; ``L_DK = 1/(DK) Σ_i Σ_t ||G(q̃_t, ν̃_t) - v_t||²``,
with ``q̃ = (true base pose, predicted s)`` and ``ν̃ = (true base twist, predicted ṡ)``, over the
D links selected per sample (lower legs for locomotion tasks, plus forearms for whole-body
tasks). Each subject is evaluated on its own kinematic model.

The joints that are not predicted but move a loss link (the *context joints*, e.g. the spine
and the knee ``rotx`` of the Xsens model; :func:`pinkp.dataset.windows.context_joints`) take
their recorded values: the model is evaluated at ``s = (s̃, s_context)``, ``ṡ = (ṡ̃,
ṡ_context)``, so a real person's moving spine is not blamed on the predicted joints, and the
gradients reach the predicted joints only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from pinkp.body import LOCOMOTION_TASKS, LOWER_LEGS
from pinkp.dataset.windows import PHYSICS_KEYS, WindowDataset
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel, physics_loss
from pinkp.kinematics_torch import TorchKinematics

#: How ``L_pos`` and ``L_vel`` weigh an error: ``squared`` is the paper's; ``absolute`` fits
#: the conditional median instead of the mean of the futures a window has, which is what the
#: MAE metrics score (a person standing still who starts walking in a tenth of the training
#: windows is predicted to stay still, not to move a tenth of a step).
DATA_NORMS = {"squared": torch.square, "absolute": torch.abs, "relative": torch.abs}
#: ``relative`` is ``absolute`` with each window's errors divided by how far its true future
#: moves from the last buffered state (mean over steps and joints, radians) plus this floor,
#: the weights normalised to mean 1 over the batch: a still window's error then counts as
#: much, relative to holding the last state, as a walking window's.
RELATIVE_FLOOR = 0.02
#: The implementations of the physics losses' kinematics: the fused Rust pass on host memory
#: (:func:`pinkp.kinematics.physics_loss`, the faster on a CPU), or torch operations on the
#: batch's own device (:mod:`pinkp.kinematics_torch`, no host round trip on a GPU).
KINEMATICS = ("rust", "torch")
#: How the physics terms weigh a window: ``uniform`` alike (the paper's), ``relative`` by the
#: data loss's ``relative`` weights (:func:`relative_weights`), so that the squared link errors
#: of a slow window, a few millimetres, are not drowned by a fast walk's centimetres.
PHYSICS_WEIGHTINGS = ("uniform", "relative")


@dataclass(frozen=True)
class LossWeights:
    """λ1..λ4 of ``L_total``; a zero weight switches its term off (and skips computing it);
    ``data``: one of :data:`DATA_NORMS`."""

    pos: float = 1.0
    vel: float = 1.0
    fk: float = 1.0
    dk: float = 1.0
    data: str = "squared"
    physics_weighting: str = "uniform"

    def __post_init__(self):
        if self.data not in DATA_NORMS:
            raise InputError(f"loss data = {self.data!r}: expected one of {tuple(DATA_NORMS)}")
        if self.physics_weighting not in PHYSICS_WEIGHTINGS:
            raise InputError(
                f"loss physics_weighting = {self.physics_weighting!r}: expected one of "
                f"{PHYSICS_WEIGHTINGS}"
            )


def movement_weights(s: torch.Tensor, s_last: torch.Tensor) -> torch.Tensor:
    """``(B,)``: each window's weight under ``relative`` before normalisation, from its true
    future ``s (B, K, n)`` and last buffered state ``s_last (B, n)``: one over how far the
    future moves plus :data:`RELATIVE_FLOOR`. (Training over several processes normalises
    them over the global batch, :mod:`pinkp.distributed`.)"""
    return 1 / ((s - s_last[:, None]).abs().mean((-1, -2)) + RELATIVE_FLOOR)


def relative_weights(s: torch.Tensor, s_last: torch.Tensor) -> torch.Tensor:
    """``(B,)``: each window's weight under ``relative`` (:func:`movement_weights`), mean 1."""
    window = movement_weights(s, s_last)
    return window / window.mean()


def data_losses(
    s_pred, sdot_pred, s, sdot, norm: str = "squared", s_last=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L_pos, L_vel)`` with the errors weighed by ``norm`` (:data:`DATA_NORMS`;
    ``relative`` needs the last buffered state ``s_last (B, n)``)."""
    horizon = s.shape[-2]
    weigh = DATA_NORMS[norm]
    window = torch.ones(s.shape[0], dtype=s.dtype, device=s.device)
    if norm == "relative":
        if s_last is None:
            raise InputError("the relative data loss needs the last buffered state")
        window = relative_weights(s, s_last)
    l_pos = (window * weigh(s_pred - s).sum((-1, -2))).mean() / (2 * horizon)
    l_vel = (window * weigh(sdot_pred - sdot).sum((-1, -2))).mean() / (2 * horizon)
    return l_pos, l_vel


def link_mask(
    tasks: Sequence[str],
    task_index: torch.Tensor,
    links: Sequence[str],
    locomotion_tasks: Sequence[str] = LOCOMOTION_TASKS,
) -> torch.Tensor:
    """``(B, L)`` 1 where link l counts for the sample's task: lower legs always, the other
    links (the forearms) for whole-body tasks only (those not in ``locomotion_tasks``)."""
    whole_body = torch.tensor([t not in locomotion_tasks for t in tasks])[task_index]
    always = torch.tensor([link in LOWER_LEGS for link in links])
    return (always[None, :] | whole_body[:, None]).to(torch.get_default_dtype())


@dataclass(frozen=True)
class _Group:
    """Subjects whose loss models have the same joints: one fused call covers them."""

    subjects: torch.Tensor  # sorted subject indices
    models: list[KinematicModel]  # in that order
    context: slice | torch.Tensor | None  # its columns of s_context (see _columns)
    torch_kinematics: TorchKinematics | None = None  # with kinematics="torch"


def _columns(index: list[int], width: int) -> slice | torch.Tensor | None:
    """How a group takes its columns of ``s_context`` (``width`` wide): ``None`` for none, a
    full slice (a view, no copy) for all of them in order, else an index tensor."""
    if not index:
        return None
    return slice(None) if index == list(range(width)) else torch.tensor(index)


class PhysicsLoss:
    """``L_FK`` and ``L_DK`` over the links ``links``, with one kinematic model per subject.

    ``models`` maps a subject index to its model, whose joints are ``joints`` (the predicted
    ones, in the network's order) followed by some of ``context_joints``, the columns of the
    batch's ``s_context`` / ``sdot_context``. Build it for a dataset with :meth:`for_dataset`.

    ``kinematics`` (:data:`KINEMATICS`) picks the implementation. ``"rust"`` (the default,
    the faster on a CPU): :func:`pinkp.kinematics.physics_loss`, value and gradient in one
    Rust pass per group of subjects with the same joints (one group for a dataset of one model
    family), on host memory. ``"torch"``: :mod:`pinkp.kinematics_torch` on the device of the
    batch and predictions (all of them on one device), the gradient by autograd, with no copy
    to the host and no synchronisation (a group of subjects is then evaluated over the whole
    batch, the other subjects' samples weighted 0, rather than picking its rows, which would
    make the device report back). The two agree to rounding.
    """

    #: The keys of a batch that the loss reads.
    keys = (*PHYSICS_KEYS, "task", "subject")

    def __init__(
        self,
        models: Mapping[int, KinematicModel],
        links: Sequence[str],
        tasks: Sequence[str],
        joints: Sequence[str],
        context_joints: Sequence[str] = (),
        locomotion_tasks: Sequence[str] = LOCOMOTION_TASKS,
        kinematics: str = "rust",
    ):
        if kinematics not in KINEMATICS:
            raise InputError(f"kinematics = {kinematics!r}: expected one of {KINEMATICS}")
        self.kinematics = kinematics
        self.links, self.tasks = list(links), tuple(tasks)
        self.locomotion_tasks = tuple(locomotion_tasks)
        joints, context = tuple(joints), tuple(context_joints)
        by_joints: dict[tuple[str, ...], list[int]] = {}
        for key in sorted(models):
            names = models[key].joint_names
            extra = names[len(joints) :]
            if names[: len(joints)] != joints or not set(extra) <= set(context):
                raise InputError(
                    f"the loss model of subject {key} has the joints {names}: expected the "
                    f"predicted joints followed by context joints"
                )
            by_joints.setdefault(names, []).append(key)
        if not by_joints:
            raise InputError("PhysicsLoss needs at least one model")
        self._groups = [
            _Group(
                subjects=torch.tensor(keys),
                models=[models[k] for k in keys],
                context=_columns([context.index(j) for j in names[len(joints) :]], len(context)),
                torch_kinematics=(
                    TorchKinematics([models[k] for k in keys]) if kinematics == "torch" else None
                ),
            )
            for names, keys in by_joints.items()
        ]
        self._subjects = torch.tensor(sorted(models))
        self._on: dict[torch.device, _DeviceTables] = {}

    @classmethod
    def for_dataset(cls, dataset: WindowDataset, kinematics: str = "rust") -> PhysicsLoss:
        """The losses of ``dataset``'s windows: its subjects' models, links, tasks and context
        joints; ``kinematics``: see :class:`PhysicsLoss`."""
        return cls(
            dataset.loss_models(),
            dataset.links,
            dataset.tasks,
            dataset.joints,
            dataset.context_joints,
            dataset.locomotion_tasks,
            kinematics=kinematics,
        )

    def __call__(
        self,
        batch: Mapping[str, torch.Tensor],
        s_pred,
        sdot_pred,
        fk: bool = True,
        dk: bool = True,
        window: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(L_FK, L_DK)``; ``window (B,)``, if given, weighs each sample's terms (mean 1 keeps
        the scale; :func:`relative_weights`)."""
        if self.kinematics == "torch":
            return self._on_device(batch, s_pred, sdot_pred, fk, dk, window)
        subject = batch["subject"].cpu()
        if not torch.isin(subject, self._subjects).all():
            raise InputError("the batch holds a subject that PhysicsLoss has no model for")
        mask = link_mask(self.tasks, batch["task"].cpu(), self.links, self.locomotion_tasks)
        batch_size, horizon = s_pred.shape[:2]
        # 1/(D K) per sample (D = its active links), then the batch mean.
        weight = (mask.double() / mask.sum(-1, keepdim=True))[:, None, :].expand(
            -1, horizon, -1
        ) / (horizon * batch_size)
        if window is not None:
            weight = weight * window.to(weight)[:, None, None]
        l_fk = l_dk = s_pred.new_zeros((), dtype=torch.float64)
        for group in self._groups:
            rows = None if len(self._groups) == 1 else torch.isin(subject, group.subjects)
            if rows is not None and not rows.any():
                continue

            def take(x: torch.Tensor, rows=rows) -> torch.Tensor:
                return x if rows is None else x[rows]

            s, sdot = take(s_pred), take(sdot_pred)
            if group.context is not None:
                s_context = take(batch["s_context"])[..., group.context]
                sdot_context = take(batch["sdot_context"])[..., group.context]
                # One copy each, promoted to float64 (the gradient flows back to s_pred).
                s, sdot = torch.cat([s, s_context], -1), torch.cat([sdot, sdot_context], -1)
            w = take(weight)
            index = torch.searchsorted(group.subjects, take(subject))
            a, b = physics_loss(
                group.models,
                self.links,
                take(batch["base_pose"]),
                take(batch["base_twist"]),
                s,
                sdot,
                take(batch["link_p"]),
                take(batch["link_R"]),
                take(batch["link_v"]) if dk else None,
                w if fk else torch.zeros_like(w),
                w if dk else None,
                model_index=index[:, None].expand(-1, horizon),
            )
            l_fk, l_dk = l_fk + a, l_dk + b
        return l_fk, l_dk

    def _tables(self, device: torch.device) -> _DeviceTables:
        """The loss's lookup tables on ``device``, made once."""
        if device not in self._on:
            whole_body = [task not in self.locomotion_tasks for task in self.tasks]
            self._on[device] = _DeviceTables(
                subjects=self._subjects.to(device),
                whole_body=torch.tensor(whole_body, device=device),
                always=torch.tensor([link in LOWER_LEGS for link in self.links], device=device),
                groups=[g.subjects.to(device) for g in self._groups],
                context=[
                    g.context.to(device) if isinstance(g.context, torch.Tensor) else g.context
                    for g in self._groups
                ],
            )
        return self._on[device]

    def _on_device(self, batch, s_pred, sdot_pred, fk, dk, window):
        """``kinematics="torch"``: the loss on the predictions' device, without reading
        anything back from it (a subject without a model is an asynchronous device assertion
        there, an :class:`~pinkp.errors.InputError` on the CPU)."""
        device = s_pred.device
        tables = self._tables(device)
        subject, task = batch["subject"].to(device), batch["task"].to(device)
        known = torch.isin(subject, tables.subjects).all()
        if device.type == "cpu":
            if not known:
                raise InputError("the batch holds a subject that PhysicsLoss has no model for")
        else:
            torch._assert_async(
                known, "the batch holds a subject that PhysicsLoss has no model for"
            )
        mask = (tables.always[None, :] | tables.whole_body[task][:, None]).double()
        batch_size, horizon = s_pred.shape[:2]
        # 1/(D K) per sample (D = its active links), then the batch mean (as the Rust path).
        weight = (mask / mask.sum(-1, keepdim=True))[:, None, :].expand(-1, horizon, -1) / (
            horizon * batch_size
        )
        if window is not None:
            weight = weight * window.to(weight)[:, None, None]
        l_fk = l_dk = s_pred.new_zeros((), dtype=torch.float64)
        for group, subjects, context in zip(
            self._groups, tables.groups, tables.context, strict=True
        ):
            w = weight
            if len(self._groups) > 1:
                # The whole batch, the other groups' samples at weight 0 (their targets then
                # count for nothing, whatever model evaluates them).
                w = w * torch.isin(subject, subjects).to(w)[:, None, None]
            index = None  # one model: no per-state pick of its constants
            if len(group.models) > 1:
                index = torch.searchsorted(subjects, subject).clamp(max=len(subjects) - 1)
                index = index[:, None].expand(-1, horizon)
            s, sdot = s_pred, sdot_pred
            if context is not None:
                s_context, sdot_context = batch["s_context"], batch["sdot_context"]
                s = torch.cat([s, s_context[..., context]], -1)
                sdot = torch.cat([sdot, sdot_context[..., context]], -1)
            a, b = group.torch_kinematics.physics_loss(
                self.links,
                batch["base_pose"],
                batch["base_twist"],
                s,
                sdot,
                batch["link_p"],
                batch["link_R"],
                batch["link_v"] if dk else None,
                w if fk else torch.zeros_like(w),
                w if dk else None,
                model_index=index,
            )
            l_fk, l_dk = l_fk + a, l_dk + b
        return l_fk, l_dk


@dataclass(frozen=True)
class _DeviceTables:
    """A :class:`PhysicsLoss`'s lookup tables on one device (``kinematics="torch"``)."""

    subjects: torch.Tensor  # every subject with a model, sorted
    whole_body: torch.Tensor  # (tasks,) bool: the task is not a locomotion task
    always: torch.Tensor  # (L,) bool: the link counts for every task (the lower legs)
    groups: list[torch.Tensor]  # each group's sorted subjects
    context: list[slice | torch.Tensor | None]  # each group's columns of s_context
