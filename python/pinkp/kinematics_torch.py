"""The kinematics of the physics losses in plain torch, on any device.

Why it exists: :func:`pinkp.kinematics.physics_loss` runs in Rust on host memory, so a model
training on a GPU would copy every batch's states to the host and the gradients back, and wait
for both, at every step. This module computes the same numbers with torch operations on the
tensors' own device (no host round trip, no synchronisation), differentiable by autograd.
On the CPU the fused Rust op stays the default: it is four to five times faster there
(benchmarks/kinematics.py, task (c), in docs/benchmarks.md: the 256 x 60 x 4-link loss forward
and backward on one thread).

The kinematic tree is not parsed here: it is the Rust model's own
(:meth:`pinkp.kinematics.KinematicModel.structure`), with the joints left out of a model
folded into constant transforms at 0 or at their ``held`` positions, and sensor frames as
links' fixed offsets, exactly as the Rust recursions see them. Conventions are those of
:mod:`pinkp.kinematics` (docs/design.md §2): the floating base is the URDF root with pose
``base_pose`` (4x4); MIXED twists ``(ṗ, ω)`` in the world frame; Jacobians 6 x (6 + n), rows
``[linear; angular]``, columns ``[base linear, base angular, joints]``.

How: each requested frame's pose is the product of the transforms on its path from the base,
``H_B · P_1 M_1(s) · ... · P_d M_d(s) · offset`` (a node's constant placement ``P`` and its
joint's motion ``M``). The paths of all frames, and with several models those of every state's
own model (their constants stacked, picked by ``model_index``), are walked together level by
level, padded with identities: a loop of a few tens of steps (none over states) whose tensors
hold the whole batch. Two walks (:data:`STRATEGIES`) compute the same numbers. On the CPU,
``columns``: states last and components first, the layout in which torch's elementwise ops run
fastest there; a rotation is kept as its three columns, and a revolute joint about a
coordinate axis mixes two of them, as the Rust core does (other axes: Rodrigues' formula);
an entry that does not move in a step reads an appended zero column of ``s``, an exact
identity. Elsewhere, ``matrices``: one batched 3x3 product per level, ``P R(a, q) = P + sin
q · P[a]x + (1 - cos q) · P[a]x²`` built for all levels at once, about half the kernel
launches, which are what a GPU step of this size costs. Twists come from the same walk (``ω``
gains ``ṡ a`` at each revolute joint, ``ṗ`` gains ``ω × Δp`` at each translation, or the sum
over the chain ``ṡ_k a_k × (p - o_k)``), Jacobian columns from the joints' world axes ``a``
and origins ``o``: ``(a × (p - o), a)``.

>>> tk = TorchKinematics(KinematicModel.from_urdf(urdf, PAPER_JOINTS))  # doctest: +SKIP
>>> p, R = tk.link_poses(["LeftLowerLeg"], base_pose, s)  # (..., 1, 3), (..., 1, 3, 3)
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel, Links, _names, loss_target

__all__ = [
    "TorchKinematics",
    "jacobians",
    "link_poses",
    "link_twists",
    "physics_loss",
    "torch_kinematics",
]


#: How :class:`TorchKinematics` walks the chains. ``columns``: the batch in the last dimension,
#: a rotation as its three columns, a joint about a coordinate axis mixing two of them (few
#: arithmetic operations over long contiguous rows: the faster on a CPU). ``matrices``: whole
#: 3x3 transforms composed by batched matrix products, one per chain level (about a third of
#: the kernels: the faster where each launch costs, as on a GPU). ``auto``: columns on the CPU,
#: matrices elsewhere. The two agree to rounding.
STRATEGIES = ("auto", "columns", "matrices")
#: Rotations about the coordinate axes, which mix two columns of the rotation they follow (as
#: the Rust core's ``Axis::rotate``): ``c_i' = cos c_i + sin c_j``, ``c_j' = cos c_j - sin c_i``.
_MIX = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}
_AXIS_COLUMN = {"x": 0, "y": 1, "z": 2}
_COORDINATE = {(1.0, 0.0, 0.0): "x", (0.0, 1.0, 0.0): "y", (0.0, 0.0, 1.0): "z"}


@dataclass(frozen=True)
class _Step:
    """One step of a plan: ``translate`` (by a constant vector in the current frame),
    ``rotate`` (by a constant rotation), or a joint motion, ``x``/``y``/``z`` (revolute about
    that coordinate axis), ``revolute`` (about another axis) or ``prismatic``."""

    kind: str
    constant: int  # its row of the plan's translations, rotations or axes; -1 if none
    motion: int  # a motion's row of the plan's dof table; -1 for constant steps


@dataclass(frozen=True)
class _Plan:
    """How to walk the chains of L frames in M models, level by level, as constant tensors
    with the model last (``(..., L, M)``), so that picking each state's model is one index.

    Level d of every chain (the d-th transform from the base: a node's placement and motion,
    or the frame's fixed offset; padded with identities) becomes a translation step where one
    of the L x M entries translates, a rotation step where one rotates, and one motion step per
    kind of joint at that level. An entry that does not move in a motion step reads the zero
    column ``n`` of ``s``, an exact identity, so that entries of different kinds share levels.
    """

    steps: tuple[_Step, ...]
    translations: torch.Tensor  # (St, 3, L, M): t in the current frame
    rotations: torch.Tensor  # (Sr, 3, 3, L, M): P[j, k]
    axes: torch.Tensor  # (Sa, 3, L, M): the axes of the revolute and prismatic steps
    skews: torch.Tensor  # (Sa, 3, 3, L, M): [a]x (revolute steps; zero for prismatic ones)
    squares: torch.Tensor  # (Sa, 3, 3, L, M): [a]x²
    dof: torch.Tensor  # (Sm, L, M) int64: each motion step's column of s per entry
    shared_dof: bool  # every model has the same dof table (then one index_select reads q)

    def to(self, device: torch.device, dtype: torch.dtype) -> _Plan:
        fields = dict(vars(self))
        for name, value in fields.items():
            if isinstance(value, torch.Tensor):
                fields[name] = value.to(device, dtype if value.is_floating_point() else None)
        return _Plan(**fields)

    def pick(self, model_index: torch.Tensor | None) -> _Plan:
        """Each state's constants, ``(..., L, N)``: views (``..., L, 1``) for a single model
        (``model_index`` None), one gather per tensor for N states' ``model_index``."""
        if model_index is None:
            return self
        fields = dict(vars(self))
        for name, value in fields.items():
            if isinstance(value, torch.Tensor) and not (name == "dof" and self.shared_dof):
                fields[name] = value[..., model_index]
        return _Plan(**fields)


def _skew(a: np.ndarray) -> np.ndarray:
    x, y, z = a
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


#: One entry of a chain: the 4x4 transform from the previous frame, the joint's motion kind
#: (``x``, ``y``, ``z``, ``revolute``, ``prismatic``; None for a frame's fixed offset), its
#: unit axis and its column of ``s`` (``n`` for none).
_Entry = tuple[np.ndarray, str | None, np.ndarray | None, int]


def _chains_of(models: Sequence[KinematicModel], links: list[str]) -> list[list[list[_Entry]]]:
    """``chains[m][l]``: the path of link ``l`` in model ``m`` from the base outwards, read
    off the Rust tree."""
    n = models[0].dofs
    chains = []
    for model in models:
        st = model.structure()
        per_link = []
        for frame in model.frame_indices(links):
            nodes, k = [], int(st.frame_node[frame])
            while k >= 0:
                nodes.append(k)
                k = int(st.node_parent[k])
            chain: list[_Entry] = []
            for k in reversed(nodes):
                axis = st.node_axis[k]
                if not st.node_revolute[k]:
                    kind = "prismatic"
                else:
                    kind = _COORDINATE.get(tuple(float(a) for a in axis), "revolute")
                chain.append((st.node_placement[k], kind, axis, int(st.node_dof[k])))
            chain.append((st.frame_offset[frame], None, None, n))
            per_link.append(chain)
        chains.append(per_link)
    return chains


def _plan(models: Sequence[KinematicModel], links: list[str]) -> _Plan:
    """The column walk's plan of ``links`` in ``models`` (float64, on the CPU)."""
    n, m_count, l_count = models[0].dofs, len(models), len(links)
    chains = _chains_of(models, links)
    depth = max((len(c) for per_link in chains for c in per_link), default=0)
    steps: list[_Step] = []
    translations, rotations, axes, skews, squares, dof = [], [], [], [], [], []
    eye = np.eye(3)
    for d in range(depth):
        t = np.zeros((3, l_count, m_count))
        rot = np.tile(eye[:, :, None, None], (1, 1, l_count, m_count))
        kinds: dict[str, list[tuple[int, int, np.ndarray, int]]] = {}
        for i, per_link in enumerate(chains):
            for j, chain in enumerate(per_link):
                if d >= len(chain):
                    continue
                pose, kind, axis, column = chain[d]
                t[:, j, i], rot[:, :, j, i] = pose[:3, 3], pose[:3, :3]
                if kind is not None:
                    kinds.setdefault(kind, []).append((i, j, axis, column))
        if np.any(t != 0):
            steps.append(_Step("translate", len(translations), -1))
            translations.append(t)
        if np.any(rot != eye[:, :, None, None]):
            steps.append(_Step("rotate", len(rotations), -1))
            rotations.append(rot)
        for kind in ("x", "y", "z", "revolute", "prismatic"):
            if kind not in kinds:
                continue
            row = np.full((l_count, m_count), n, np.int64)
            a = np.zeros((3, l_count, m_count))
            k1, k2 = np.zeros((3, 3, l_count, m_count)), np.zeros((3, 3, l_count, m_count))
            for i, j, axis, column in kinds[kind]:
                row[j, i], a[:, j, i] = column, axis
                if kind == "revolute":
                    k1[:, :, j, i] = _skew(axis)
                    k2[:, :, j, i] = _skew(axis) @ _skew(axis)
            constant = -1
            if kind in ("revolute", "prismatic"):
                constant = len(axes)
                axes.append(a)
                skews.append(k1)
                squares.append(k2)
            steps.append(_Step(kind, constant, len(dof)))
            dof.append(row)

    def stack(arrays: list[np.ndarray], shape: tuple[int, ...], dtype=np.float64) -> torch.Tensor:
        out = np.stack(arrays) if arrays else np.zeros((0, *shape), dtype)
        return torch.from_numpy(out.astype(dtype))

    lm = (l_count, m_count)
    dof_table = stack(dof, lm, np.int64)
    return _Plan(
        steps=tuple(steps),
        translations=stack(translations, (3, *lm)),
        rotations=stack(rotations, (3, 3, *lm)),
        axes=stack(axes, (3, *lm)),
        skews=stack(skews, (3, 3, *lm)),
        squares=stack(squares, (3, 3, *lm)),
        dof=dof_table,
        shared_dof=bool((dof_table == dof_table[..., :1]).all()),
    )


@dataclass(frozen=True)
class _Matrices:
    """The matrix walk's plan: level d of the L x M chains as whole transforms, ``(D, M, L,
    ...)`` (the model second, so that picking each state's model is one index): a revolute
    motion is ``P R(a, q) = P + sin q · P[a]x + (1 - cos q) · P[a]x²``, elementwise."""

    rot: torch.Tensor  # (D, M, L, 3, 3): the placement P
    rot_sin: torch.Tensor  # (D, M, L, 3, 3): P [a]x (0 for other entries)
    rot_cos: torch.Tensor  # (D, M, L, 3, 3): P [a]x²
    pos: torch.Tensor  # (D, M, L, 3): the placement's translation
    slide: torch.Tensor  # (D, M, L, 3): P a for prismatic entries, else 0
    axis: torch.Tensor  # (D, M, L, 3): a for joint entries, 0 for fixed ones
    revolute: torch.Tensor  # (D, M, L): 1 for revolute entries, else 0
    prismatic: torch.Tensor  # (D, M, L): 1 for prismatic entries, else 0
    dof: torch.Tensor  # (D, M, L) int64: the entry's column of s, n (a zero column) if fixed
    has_prismatic: bool
    shared_dof: bool

    def to(self, device: torch.device, dtype: torch.dtype) -> _Matrices:
        fields = dict(vars(self))
        for name, value in fields.items():
            if isinstance(value, torch.Tensor):
                fields[name] = value.to(device, dtype if value.is_floating_point() else None)
        return _Matrices(**fields)

    def pick(self, model_index: torch.Tensor | None) -> _Matrices:
        """Each state's constants, ``(D, N, L, ...)`` (``(D, 1, L, ...)`` views for a single
        model, ``model_index`` None)."""
        if model_index is None:
            return self
        fields = dict(vars(self))
        for name, value in fields.items():
            if isinstance(value, torch.Tensor) and not (name == "dof" and self.shared_dof):
                fields[name] = value[:, model_index]
        return _Matrices(**fields)


def _matrices(models: Sequence[KinematicModel], links: list[str]) -> _Matrices:
    """The matrix walk's plan of ``links`` in ``models`` (float64, on the CPU)."""
    n, m_count, l_count = models[0].dofs, len(models), len(links)
    chains = _chains_of(models, links)
    depth = max((len(c) for per_link in chains for c in per_link), default=1)
    shape = (depth, m_count, l_count)
    rot = np.tile(np.eye(3), (*shape, 1, 1))
    rot_sin, rot_cos = np.zeros((*shape, 3, 3)), np.zeros((*shape, 3, 3))
    pos, slide, axis = (np.zeros((*shape, 3)) for _ in range(3))
    revolute, prismatic = np.zeros(shape), np.zeros(shape)
    dof = np.full(shape, n, np.int64)
    for i, per_link in enumerate(chains):
        for j, chain in enumerate(per_link):
            for d, (pose, kind, a, column) in enumerate(chain):
                rot[d, i, j], pos[d, i, j] = pose[:3, :3], pose[:3, 3]
                if kind is None:
                    continue
                axis[d, i, j], dof[d, i, j] = a, column
                if kind == "prismatic":
                    slide[d, i, j], prismatic[d, i, j] = pose[:3, :3] @ a, 1.0
                else:
                    k = _skew(a)
                    rot_sin[d, i, j], rot_cos[d, i, j] = pose[:3, :3] @ k, pose[:3, :3] @ k @ k
                    revolute[d, i, j] = 1.0
    arrays = dict(
        rot=rot,
        rot_sin=rot_sin,
        rot_cos=rot_cos,
        pos=pos,
        slide=slide,
        axis=axis,
        revolute=revolute,
        prismatic=prismatic,
        dof=dof,
    )
    return _Matrices(
        **{k: torch.from_numpy(v) for k, v in arrays.items()},
        has_prismatic=bool(prismatic.any()),
        shared_dof=bool((dof == dof[:, :1]).all()),
    )


def _combine(columns: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """``Σ_j columns[j] x[j]``: a rotation (given by its columns, ``(3, L, N)`` each) applied
    to the vectors ``x (3, L, N or 1)``. Plain products and sums: ``addcmul`` would save a
    kernel forward and cost several in its backward."""
    return columns[0] * x[0] + columns[1] * x[1] + columns[2] * x[2]


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a × b`` over the first dimension (the components), broadcasting the others. On the
    CPU by components, which is several times faster there than ``linalg.cross`` on this
    layout; elsewhere one ``linalg.cross`` kernel (launches are what costs on a GPU)."""
    if a.device.type != "cpu":
        return torch.linalg.cross(a, b, dim=0)
    (a0, a1, a2), (b0, b1, b2) = a.unbind(0), b.unbind(0)
    return torch.stack(
        torch.broadcast_tensors(a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)
    )


@dataclass
class _Pass:
    """One walk of the plan for N states, components first and states last (``(3, L, N)``):
    the frames' positions, the columns of their rotations, their MIXED twists if asked, and,
    if asked, each motion step's world axis and the origin of its joint."""

    p: torch.Tensor
    columns: list[torch.Tensor]
    v: torch.Tensor | None = None
    w: torch.Tensor | None = None
    axes: list[torch.Tensor] = field(default_factory=list)
    origins: list[torch.Tensor] = field(default_factory=list)
    # Per motion step: True (revolute), False (prismatic), or masks (revolute, prismatic)
    # ``(L, N or 1)`` where a step mixes kinds; entries that do not move have a zero axis or
    # the dof n.
    revolute: list[bool | tuple[torch.Tensor, torch.Tensor]] = field(default_factory=list)
    dof: torch.Tensor | None = None  # (Sm, L, N or 1): each motion step's column of s


def _floating_dtype(tensors: Sequence[torch.Tensor]) -> torch.dtype:
    """The promoted dtype of the inputs, or the default float dtype if none is floating
    (as :mod:`pinkp.kinematics` promotes)."""
    dtype = functools.reduce(torch.promote_types, (t.dtype for t in tensors))
    return dtype if dtype.is_floating_point else torch.get_default_dtype()


class TorchKinematics:
    """The kinematics of one or several :class:`~pinkp.kinematics.KinematicModel` with the
    same joints (e.g. one per subject, with different link lengths), as torch operations.

    Every method takes states with any leading batch dimensions (broadcast against each
    other), float32 or float64 on any one device, and returns tensors on that device in the
    promoted dtype, differentiable by autograd (in ``s`` and ``sdot``, and in the base pose,
    base twist and targets too where those require grad). ``model_index`` (``(...)``, integer,
    broadcast to the batch) picks each state's model where there are several. Inputs are
    checked for shapes and devices, not for finite values or rigid base poses (the Rust op's
    checks): those would need the device to report back. Constant tensors are built once per
    links, device and dtype and kept. ``strategy``: how the chains are walked
    (:data:`STRATEGIES`).
    """

    def __init__(self, models: KinematicModel | Sequence[KinematicModel], strategy: str = "auto"):
        if strategy not in STRATEGIES:
            raise InputError(f"strategy = {strategy!r}: expected one of {STRATEGIES}")
        self.strategy = strategy
        models = (models,) if isinstance(models, KinematicModel) else tuple(models)
        if not models or not all(isinstance(m, KinematicModel) for m in models):
            raise InputError("TorchKinematics needs one or more KinematicModel")
        if any(m.joint_names != models[0].joint_names for m in models):
            raise InputError("TorchKinematics needs models with the same joints")
        self.models = models
        self._cpu: dict[tuple, _Plan | _Matrices] = {}
        self._on: dict[tuple, _Plan | _Matrices] = {}

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.models[0].joint_names

    @property
    def dofs(self) -> int:
        return self.models[0].dofs

    def __repr__(self) -> str:
        return f"TorchKinematics({len(self.models)} model(s), dofs={self.dofs})"

    # -- inputs -----------------------------------------------------------------------------

    def _links(self, links: Links) -> tuple[str, ...]:
        names = _names(links)
        for m in self.models:
            m.frame_indices(names)  # UnknownNameError names the offending link
        return tuple(names)

    def _constants(self, links: tuple[str, ...], strategy: str, device, dtype):
        key = (links, strategy, torch.device(device), dtype)
        if key not in self._on:
            if key[:2] not in self._cpu:
                build = _plan if strategy == "columns" else _matrices
                self._cpu[key[:2]] = build(self.models, list(links))
            self._on[key] = self._cpu[key[:2]].to(*key[2:])
        return self._on[key]

    def _states(self, **tensors: torch.Tensor) -> tuple[tuple[int, ...], list[torch.Tensor]]:
        """Checks the states' types, trailing shapes and device; returns the broadcast batch
        shape and the states expanded to it in the promoted floating dtype."""
        trailing = {"base_pose": (4, 4), "base_twist": (6,), "s": (self.dofs,)}
        trailing["sdot"] = trailing["s"]
        for name, t in tensors.items():
            if not isinstance(t, torch.Tensor):
                raise InputError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
            want = trailing[name]
            if t.ndim < len(want) or tuple(t.shape[t.ndim - len(want) :]) != want:
                shape = "(..., " + ", ".join(map(str, want)) + ")"
                raise InputError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
        devices = {t.device for t in tensors.values()}
        if len(devices) > 1:
            where = ", ".join(f"{k} on {t.device}" for k, t in tensors.items())
            raise InputError(f"the states must be on one device: {where}")
        try:
            batch = torch.broadcast_shapes(
                *(t.shape[: t.ndim - len(trailing[k])] for k, t in tensors.items())
            )
        except RuntimeError:
            shapes = ", ".join(f"{k}{tuple(t.shape)}" for k, t in tensors.items())
            raise InputError(f"batch dimensions do not broadcast: {shapes}") from None
        dtype = _floating_dtype(list(tensors.values()))
        out = [t.to(dtype).expand(*batch, *trailing[k]) for k, t in tensors.items()]
        return tuple(batch), out

    def _model_index(self, model_index, batch: tuple[int, ...], device) -> torch.Tensor | None:
        """Each state's model index (flat over the batch), or None for a single model."""
        if model_index is None:
            if len(self.models) > 1:
                raise InputError("model_index is needed with several models")
            return None
        if not isinstance(model_index, torch.Tensor):
            model_index = torch.as_tensor(model_index)
        if (
            model_index.is_floating_point()
            or model_index.is_complex()
            or (model_index.dtype == torch.bool)
        ):
            raise InputError(f"model_index must be an integer tensor, got {model_index.dtype}")
        try:
            index = model_index.expand(batch)
        except RuntimeError:
            raise InputError(
                f"model_index of shape {tuple(model_index.shape)} does not broadcast to the "
                f"batch {batch}"
            ) from None
        if index.device.type == "cpu" and index.numel():
            # Checked where it costs no device round trip; on a GPU an index out of range is
            # the device's own indexing error.
            low, high = int(index.min()), int(index.max())
            if low < 0 or high >= len(self.models):
                raise InputError(
                    f"model_index must lie in [0, {len(self.models) - 1}], got {low}..{high}"
                )
        return index.to(device).reshape(-1).long()

    # -- the pass ---------------------------------------------------------------------------

    def _pass(
        self,
        links: tuple[str, ...],
        base_pose: torch.Tensor,
        s: torch.Tensor,
        model_index: torch.Tensor | None,
        base_twist: torch.Tensor | None = None,
        sdot: torch.Tensor | None = None,
        record: bool = False,
    ) -> _Pass:
        """Walks the chains of ``links`` for the states (already broadcast to one batch shape,
        flattened here to N): poses, with ``base_twist`` and ``sdot`` the twists too, and with
        ``record`` every motion step's axis and origin (for Jacobians). By columns on the CPU,
        by matrices elsewhere (``strategy="auto"``): see :data:`STRATEGIES`."""
        strategy = self.strategy
        if strategy == "auto":
            strategy = "columns" if s.device.type == "cpu" else "matrices"
        walk = self._walk_columns if strategy == "columns" else self._walk_matrices
        return walk(links, base_pose, s, model_index, base_twist, sdot, record)

    def _walk_columns(self, links, base_pose, s, model_index, base_twist, sdot, record) -> _Pass:
        """The walk level by level, sub-step by sub-step (:class:`_Plan`)."""
        n, n_links = self.dofs, len(links)
        plan = self._constants(links, "columns", s.device, s.dtype).pick(model_index)
        count = s[..., 0].numel()
        # Components first, states last: the elementwise ops below then run over long
        # contiguous rows (several times faster on the CPU than (N, L, 3) layouts).
        pose = base_pose.reshape(count, 4, 4)
        columns = list(pose[:, :3, :3].permute(2, 1, 0).unsqueeze(2).unbind(0))  # (3, 1, N)
        p = pose[:, :3, 3].T.unsqueeze(1)

        def rows(x: torch.Tensor) -> torch.Tensor:
            """Each motion step's value of ``x (N, n)`` per entry, ``(Sm, L, N)``; entries that
            do not move in a step read an appended zero column."""
            table = torch.cat([x.reshape(count, n).T, x.new_zeros(1, count)])
            dof = plan.dof
            if model_index is None or plan.shared_dof:
                flat = dof[..., 0].reshape(-1)
                return table.index_select(0, flat).reshape(*dof.shape[:2], count)
            return torch.gather(table, 0, dof.reshape(-1, count)).reshape(dof.shape)

        q = rows(s)
        cos, sin = q.cos().unbind(0), q.sin().unbind(0)
        q = q.unbind(0)
        moving = base_twist is not None
        out = _Pass(p, columns)
        if moving:
            twist = base_twist.reshape(count, 6).T.unsqueeze(1)
            v, w = twist[:3], twist[3:]
            rate = rows(sdot).unbind(0)
        translations, rotations = plan.translations.unbind(0), plan.rotations.unbind(0)
        axes, skews, squares = plan.axes.unbind(0), plan.skews.unbind(0), plan.squares.unbind(0)
        c = columns
        for step in plan.steps:
            kind, k, m = step.kind, step.constant, step.motion
            if kind == "translate":
                t = translations[k]
                delta = _combine(c, t)
                p = p + delta
                if moving:
                    v = v + _cross(w, delta)
                continue
            if kind == "rotate":
                r = rotations[k]
                c = [_combine(c, r[:, j]) for j in range(3)]
                continue
            if kind in _MIX:
                i, j = _MIX[kind]
                ci, cj = c[i], c[j]
                c = list(c)
                c[i], c[j] = ci * cos[m] + cj * sin[m], cj * cos[m] - ci * sin[m]
                a = c[_AXIS_COLUMN[kind]]  # the rotation leaves its own axis' column
            else:
                a = _combine(c, axes[k])
                if kind == "revolute":
                    s1, s2 = skews[k], squares[k]
                    c = [
                        c[j] + sin[m] * _combine(c, s1[:, j]) + (1 - cos[m]) * _combine(c, s2[:, j])
                        for j in range(3)
                    ]
                else:  # prismatic: the origin slides along the axis
                    delta = q[m] * a
                    p = p + delta
                    if moving:
                        v = v + _cross(w, delta) + rate[m] * a
            if moving and kind != "prismatic":
                w = w + rate[m] * a
            if record:
                out.axes.append(a)
                out.origins.append(p)
                out.revolute.append(kind != "prismatic")
        shape = (3, n_links, count)
        out.p = p.expand(shape)
        out.columns = [x.expand(shape) for x in c]
        if moving:
            out.v, out.w = v.expand(shape), w.expand(shape)
        if record:
            dof = plan.dof
            if model_index is not None and plan.shared_dof:
                dof = dof[..., :1]
            out.dof = dof
        return out

    def _walk_matrices(self, links, base_pose, s, model_index, base_twist, sdot, record) -> _Pass:
        """The walk level by level with whole 3x3 transforms (:class:`_Matrices`), its results
        as views in :class:`_Pass`'s layout."""
        n, n_links = self.dofs, len(links)
        plan = self._constants(links, "matrices", s.device, s.dtype).pick(model_index)
        count = s[..., 0].numel()
        depth = plan.dof.shape[0]
        pose = base_pose.reshape(count, 4, 4)

        def rows(x: torch.Tensor) -> torch.Tensor:
            """``x (N, n)`` at every chain entry, ``(D, N, L)``; fixed entries read an appended
            zero column."""
            table = torch.cat([x.reshape(count, n), x.new_zeros(count, 1)], -1)
            if model_index is None or plan.shared_dof:
                flat = plan.dof[:, 0].reshape(-1)
                return table.index_select(1, flat).reshape(count, depth, n_links).transpose(0, 1)
            return torch.gather(table.expand(depth, count, n + 1), 2, plan.dof)

        q = rows(s)
        sin, cos = q.sin()[..., None, None], q.cos()[..., None, None]
        rot = plan.rot + sin * plan.rot_sin + (1 - cos) * plan.rot_cos
        pos = plan.pos + q[..., None] * plan.slide if plan.has_prismatic else plan.pos
        moving = base_twist is not None
        # Whole (N, L, ...) operands, made contiguous once: a broadcast operand would make
        # every batched product below copy it first.
        full = (depth, count, n_links, 3)
        pos = pos.expand(full).contiguous()
        axis = plan.axis.expand(full).contiguous() if moving or record else pos
        R = pose[:, None, :3, :3].expand(count, n_links, 3, 3).contiguous()
        p = pose[:, None, :3, 3]
        axes, origins = [], []
        # unbind, not rot[d]: its backward stacks the D gradients once, where D selects would
        # each fill a zero tensor of the whole stack.
        for rot_d, pos_d, axis_d in zip(rot.unbind(0), pos.unbind(0), axis.unbind(0), strict=True):
            p = p + (R @ pos_d.unsqueeze(-1)).squeeze(-1)
            R = R @ rot_d
            if moving or record:
                axes.append((R @ axis_d.unsqueeze(-1)).squeeze(-1))
                origins.append(p)
        p, R = p.expand(count, n_links, 3), R.expand(count, n_links, 3, 3)
        out = _Pass(p.permute(2, 1, 0), list(R.permute(3, 2, 1, 0).unbind(0)))
        if moving:
            a, o = torch.stack(axes), torch.stack(origins)  # (D, N, L, 3)
            w = rows(sdot)[..., None] * a  # ṡ_k a_k, 0 at fixed entries (a = 0)
            lever = p - o
            if plan.has_prismatic:
                spin = w * plan.revolute[..., None]
                lin = torch.linalg.cross(spin, lever, dim=-1) + w * plan.prismatic[..., None]
            else:
                spin, lin = w, torch.linalg.cross(w, lever, dim=-1)
            twist = base_twist.reshape(count, 1, 6)
            v_b, w_b = twist[..., :3], twist[..., 3:]
            lever_b = p - pose[:, None, :3, 3]
            v = v_b + torch.linalg.cross(w_b.expand_as(lever_b), lever_b, dim=-1) + lin.sum(0)
            out.v, out.w = v.permute(2, 1, 0), (w_b + spin.sum(0)).permute(2, 1, 0)
        if record:
            out.axes = [a.permute(2, 1, 0) for a in axes]
            out.origins = [o.permute(2, 1, 0) for o in origins]
            if plan.has_prismatic:
                masks = zip(
                    plan.revolute.transpose(1, 2), plan.prismatic.transpose(1, 2), strict=True
                )
                out.revolute = list(masks)
            else:  # fixed entries have a zero axis: their columns vanish either way
                out.revolute = [True] * depth
            dof = plan.dof[:, :1] if model_index is None or plan.shared_dof else plan.dof
            out.dof = dof.transpose(1, 2)
        return out

    @staticmethod
    def _poses(run: _Pass, batch: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """``(..., L, 3)`` positions and ``(..., L, 3, 3)`` rotations of a pass."""
        n_links = run.p.shape[1]
        p = run.p.permute(2, 1, 0).reshape(*batch, n_links, 3)
        R = torch.stack(run.columns).permute(3, 2, 1, 0).reshape(*batch, n_links, 3, 3)
        return p, R

    # -- queries ----------------------------------------------------------------------------

    def link_poses(
        self,
        links: Links,
        base_pose: torch.Tensor,
        s: torch.Tensor,
        model_index: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """World positions ``(..., L, 3)`` and rotations ``(..., L, 3, 3)`` of ``links``
        (links or sensor frames); ``base_pose (..., 4, 4)``, ``s (..., n)``."""
        names = self._links(links)
        batch, (base_pose, s) = self._states(base_pose=base_pose, s=s)
        index = self._model_index(model_index, batch, s.device)
        return self._poses(self._pass(names, base_pose, s, index), batch)

    def jacobians(
        self,
        links: Links,
        base_pose: torch.Tensor,
        s: torch.Tensor,
        model_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """MIXED Jacobians ``(..., L, 6, 6 + n)``: ``v_i = J_i ν`` with ``ν = (ṗ_B, ω_B, ṡ)``."""
        names = self._links(links)
        batch, (base_pose, s) = self._states(base_pose=base_pose, s=s)
        index = self._model_index(model_index, batch, s.device)
        run = self._pass(names, base_pose, s, index, record=True)
        n, n_links, count = self.dofs, len(names), run.p.shape[-1]
        columns = []
        for a, o, kind in zip(run.axes, run.origins, run.revolute, strict=True):
            a = a.expand_as(run.p)
            if kind is True:
                columns.append(torch.cat([_cross(a, run.p - o), a]))
            elif kind is False:
                columns.append(torch.cat([a, torch.zeros_like(a)]))
            else:
                revolute, prismatic = kind
                lin = _cross(a, run.p - o) * revolute + a * prismatic
                columns.append(torch.cat([lin, a * revolute]))
        steps = len(columns)
        joints = run.p.new_zeros(count, n_links, 6, n + 1)
        if steps:
            # (Sm, 6, L, N) -> (N, L, 6, Sm), into column dof (n, dropped, where an entry does
            # not move in a step); a joint moves a frame in one step at most.
            values = torch.stack(columns).permute(3, 2, 1, 0)
            where = run.dof.expand(steps, n_links, count).permute(2, 1, 0).unsqueeze(2)
            joints = joints.scatter_add(-1, where.expand(count, n_links, 6, steps), values)
        r = (run.p - base_pose.reshape(count, 4, 4)[:, :3, 3].T.unsqueeze(1)).permute(2, 1, 0)
        x, y, z = r.unbind(-1)
        o = torch.zeros_like(x)
        # ṗ_i gains ω_B × r = -[r]x ω_B.
        minus_skew = torch.stack(
            [torch.stack([o, z, -y], -1), torch.stack([-z, o, x], -1), torch.stack([y, -x, o], -1)],
            -2,
        )
        eye = torch.eye(3, dtype=r.dtype, device=r.device).expand(count, n_links, 3, 3)
        base = torch.cat(
            [torch.cat([eye, minus_skew], -1), torch.cat([torch.zeros_like(eye), eye], -1)], -2
        )
        return torch.cat([base, joints[..., :n]], -1).reshape(*batch, n_links, 6, 6 + n)

    def link_twists(
        self,
        links: Links,
        base_pose: torch.Tensor,
        base_twist: torch.Tensor,
        s: torch.Tensor,
        sdot: torch.Tensor,
        model_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """MIXED twists ``(ṗ, ω)`` of ``links``: ``(..., L, 6)``; ``base_twist (..., 6)`` is
        ``(ṗ_B, ω_B)`` in the world frame."""
        names = self._links(links)
        batch, (base_pose, base_twist, s, sdot) = self._states(
            base_pose=base_pose, base_twist=base_twist, s=s, sdot=sdot
        )
        index = self._model_index(model_index, batch, s.device)
        run = self._pass(names, base_pose, s, index, base_twist, sdot)
        return torch.cat([run.v, run.w]).permute(2, 1, 0).reshape(*batch, len(names), 6)

    def physics_loss(
        self,
        links: Links,
        base_pose: torch.Tensor,
        base_twist: torch.Tensor,
        s: torch.Tensor,
        sdot: torch.Tensor,
        target_pos: torch.Tensor,
        target_rot: torch.Tensor,
        target_twist: torch.Tensor | None,
        pose_weight: torch.Tensor,
        twist_weight: torch.Tensor | None,
        model_index: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Σ w (|p - p*|² + |R - R*|²_F), Σ u |v - v*|²)`` over states and links, as
        :func:`pinkp.kinematics.physics_loss` (same shapes and meaning): targets
        ``(..., L, 3)``, ``(..., L, 3, 3)``, ``(..., L, 6)``, weights ``(..., L)``;
        ``target_twist = twist_weight = None`` skips the twist term (its sum is then 0). A
        (state, link) of weight 0 counts for nothing even where its target is not finite."""
        names = self._links(links)
        batch, (base_pose, base_twist, s, sdot) = self._states(
            base_pose=base_pose, base_twist=base_twist, s=s, sdot=sdot
        )
        with_twists = target_twist is not None
        if with_twists and twist_weight is None:
            raise InputError("physics_loss: target_twist needs twist_weight")
        n_links = len(names)
        shapes = {
            "target_pos": (target_pos, (n_links, 3)),
            "target_rot": (target_rot, (n_links, 3, 3)),
            "pose_weight": (pose_weight, (n_links,)),
        }
        if with_twists:
            shapes["target_twist"] = (target_twist, (n_links, 6))
            shapes["twist_weight"] = (twist_weight, (n_links,))
        targets = {}
        for name, (t, trailing) in shapes.items():
            t = loss_target(name, t, trailing, batch)
            if t.device != s.device:
                raise InputError(f"{name} is on {t.device}, the states on {s.device}")
            targets[name] = t.to(s.dtype).reshape(-1, *trailing)
        index = self._model_index(model_index, batch, s.device)
        moving = (base_twist, sdot) if with_twists else (None, None)
        run = self._pass(names, base_pose, s, index, *moving)

        def error(value: torch.Tensor, target: torch.Tensor, weight: torch.Tensor):
            """Squared norms ``(L, N)`` of ``value - target``, ``value`` with the dims of
            ``target (N, L, ...)`` reversed, the target taken only where its weight is not 0
            (the Rust op skips those: a NaN target there must reach neither the sum nor the
            gradient)."""
            on = (weight != 0).reshape(*weight.shape, *(1,) * (target.ndim - 2))
            target = torch.where(on, target, torch.zeros((), dtype=s.dtype, device=s.device))
            dims = target.ndim - 2
            e = value - target.permute(*range(target.ndim - 1, 1, -1), 1, 0)
            return e.square().sum(tuple(range(dims)))

        w = targets["pose_weight"]
        rot = torch.stack(run.columns)  # (k, i, L, N): R[i, k], as (N, L, i, k) reversed
        fk_terms = error(run.p, targets["target_pos"], w) + error(rot, targets["target_rot"], w)
        fk = (w.T * fk_terms).sum()
        if not with_twists:
            # An exact 0 that is still part of the graph, as the Rust op's second output.
            return fk, s[..., :0].sum()
        u = targets["twist_weight"]
        twist = torch.cat([run.v, run.w])
        return fk, (u.T * error(twist, targets["target_twist"], u)).sum()


@functools.lru_cache(maxsize=32)
def _cached(models: tuple[KinematicModel, ...]) -> TorchKinematics:
    return TorchKinematics(models)


def torch_kinematics(models: KinematicModel | Sequence[KinematicModel]) -> TorchKinematics:
    """The :class:`TorchKinematics` of ``models``, built once per tuple of models (by
    identity; the 32 most recent are kept, with their constant tensors)."""
    key = (models,) if isinstance(models, KinematicModel) else tuple(models)
    return _cached(key)


def link_poses(
    model: KinematicModel, links: Links, base_pose: torch.Tensor, s: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`pinkp.kinematics.link_poses` in torch: ``(..., L, 3)``, ``(..., L, 3, 3)``."""
    return torch_kinematics(model).link_poses(links, base_pose, s)


def jacobians(
    model: KinematicModel, links: Links, base_pose: torch.Tensor, s: torch.Tensor
) -> torch.Tensor:
    """:meth:`pinkp.kinematics.KinematicModel.jacobian` in torch: ``(..., L, 6, 6 + n)``."""
    return torch_kinematics(model).jacobians(links, base_pose, s)


def link_twists(
    model: KinematicModel,
    links: Links,
    base_pose: torch.Tensor,
    base_twist: torch.Tensor,
    s: torch.Tensor,
    sdot: torch.Tensor,
) -> torch.Tensor:
    """:func:`pinkp.kinematics.link_twists` in torch: ``(..., L, 6)``."""
    return torch_kinematics(model).link_twists(links, base_pose, base_twist, s, sdot)


def physics_loss(
    model: KinematicModel | Sequence[KinematicModel],
    links: Links,
    base_pose: torch.Tensor,
    base_twist: torch.Tensor,
    s: torch.Tensor,
    sdot: torch.Tensor,
    target_pos: torch.Tensor,
    target_rot: torch.Tensor,
    target_twist: torch.Tensor | None,
    pose_weight: torch.Tensor,
    twist_weight: torch.Tensor | None,
    model_index: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`pinkp.kinematics.physics_loss`, same signature and numbers, in torch on the
    inputs' device, its gradient by autograd; see :meth:`TorchKinematics.physics_loss`."""
    return torch_kinematics(model).physics_loss(
        links,
        base_pose,
        base_twist,
        s,
        sdot,
        target_pos,
        target_rot,
        target_twist,
        pose_weight,
        twist_weight,
        model_index,
    )
