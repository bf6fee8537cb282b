"""Kinematics of URDF human models: the Rust core wrapped for numpy and torch.

Conventions (docs/design.md §2): metres and radians; world z up; the floating base is the URDF root
link with pose ``base_pose`` (4x4); MIXED velocities, i.e. a twist is ``(ṗ, ω)``, linear velocity
of the frame origin and angular velocity, both in the world frame; Jacobians are 6 x (6 + n) with
rows ``[linear; angular]`` and columns ``[base linear, base angular, joints]``.

Every array argument may carry any leading batch dimensions (they broadcast against each other),
or none. Inputs may be float32 or float64; numpy results are float64. "Links" may name links or
sensor frames (:attr:`KinematicModel.sensors`).

>>> m = KinematicModel.from_urdf("urdf/human_66dof.urdf")            # doctest: +SKIP
>>> T = m.forward_kinematics(["LeftLowerLeg"], np.eye(4), np.zeros(m.dofs))  # (1, 4, 4)
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pinkp import _pinkp_kin
from pinkp.errors import InputError

__all__ = [
    "IkResult",
    "KinematicModel",
    "KinematicStructure",
    "Sensor",
    "link_poses",
    "link_twists",
    "physics_loss",
]

Links = str | Sequence[str]


@dataclass(frozen=True)
class Sensor:
    """A sensor frame from an iDynTree ``<sensor>`` tag."""

    name: str
    type: str
    link: str
    pose: np.ndarray
    """4x4 pose of the sensor frame in its link's frame."""


@dataclass(frozen=True)
class KinematicStructure:
    """The tree of a :class:`KinematicModel` as its Rust recursions walk it
    (:meth:`KinematicModel.structure`), for other implementations of the same kinematics
    (:mod:`pinkp.kinematics_torch`) that must not re-read the URDF differently.

    One node per degree of freedom, parents before children; fixed joints and the joints left
    out (at 0 or their ``held`` positions) are folded into the constant transforms. A node's
    pose is ``parent pose · placement · motion(s[dof])``, motion a rotation by ``s[dof]`` about
    ``axis`` (revolute) or a translation by ``s[dof] · axis`` (prismatic); a frame's pose is
    ``node pose · offset`` (the base pose where ``node`` is -1).
    """

    node_parent: np.ndarray
    """``(K,)`` int: each node's parent node, -1 for the floating base."""
    node_placement: np.ndarray
    """``(K, 4, 4)``: the joint frame at ``q = 0`` in the parent node's frame."""
    node_revolute: np.ndarray
    """``(K,)`` bool: revolute (or continuous), else prismatic."""
    node_axis: np.ndarray
    """``(K, 3)``: the unit joint axis in the joint frame."""
    node_dof: np.ndarray
    """``(K,)`` int: the node's index in ``s`` (:attr:`KinematicModel.joint_names`)."""
    frame_node: np.ndarray
    """``(F,)`` int: the node each frame (links in URDF order, then sensors; the indices of
    :meth:`KinematicModel.frame_indices`) is fixed to, -1 for the base."""
    frame_offset: np.ndarray
    """``(F, 4, 4)``: each frame's fixed pose in its node's frame."""


@dataclass(frozen=True)
class IkResult:
    """Solution of :meth:`KinematicModel.inverse_kinematics`; ``...`` are the sequence dims."""

    s: np.ndarray
    """``(..., T, n)`` joint positions, within the joint limits."""
    base_pose: np.ndarray
    """``(..., T, 4, 4)`` base poses (the given ones when ``base_pose`` was passed)."""
    position_residual: np.ndarray
    """``(..., T, L)`` metres: ``|p* - p|``, unweighted; NaN without a (finite) target."""
    orientation_residual: np.ndarray
    """``(..., T, L)`` radians: the angle of ``R* Rᵀ``, unweighted; NaN without a target."""
    iterations: np.ndarray
    """``(..., T)`` int: steps tried (accepted or rejected) at each time step."""
    converged: np.ndarray
    """``(..., T)`` bool: a tolerance test, not ``max_iterations``, stopped the solver."""


def _broadcast(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a flat contiguous float64 array broadcast to ``shape``, or InputError."""
    a = np.asarray(value)
    if a.dtype.kind not in "fiu":
        raise InputError(f"{name} must be a real numeric array, got dtype {a.dtype}")
    try:
        a = np.broadcast_to(a, shape)
    except ValueError:
        raise InputError(f"{name} of shape {a.shape} does not broadcast to {shape}") from None
    return np.ascontiguousarray(a, dtype=np.float64).reshape(-1)


def _output(name: str, out, shape: tuple[int, ...], inputs: Sequence[np.ndarray]) -> np.ndarray:
    """A new array of ``shape``, or ``out`` after checking that Rust can write a result of
    ``shape`` into it in place: a writeable C-contiguous float64 numpy array of exactly that
    shape, sharing no memory with ``inputs`` (Rust reads them while it writes, GIL released)."""
    if out is None:
        return np.empty(shape)
    if not isinstance(out, np.ndarray):
        raise InputError(f"{name} must be a numpy array, got {type(out).__name__}")
    if out.dtype != np.float64 or out.shape != shape:
        raise InputError(
            f"{name} must be a float64 array of shape {shape}, got {out.dtype} {out.shape}"
        )
    if not (out.flags.c_contiguous and out.flags.writeable):
        raise InputError(f"{name} must be C-contiguous and writeable")
    if any(np.may_share_memory(out, a) for a in inputs):
        raise InputError(f"{name} shares memory with an input or the other output")
    return out


def _batched(**arrays) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """Checks trailing shapes, broadcasts leading batch dims and flattens to contiguous float64.

    ``arrays`` maps a name to ``(value, trailing_shape)``; returns the common batch shape and the
    flat arrays in the given order.
    """
    values, batch_shapes = [], []
    for name, (value, trailing) in arrays.items():
        a = np.asarray(value)
        if a.dtype.kind not in "fiu":
            raise InputError(f"{name} must be a real numeric array, got dtype {a.dtype}")
        k = len(trailing)
        if a.ndim < k or a.shape[a.ndim - k :] != trailing:
            want = "(..., " + ", ".join(map(str, trailing)) + ")"
            raise InputError(f"{name} must have shape {want}, got {a.shape}")
        values.append(a)
        batch_shapes.append(a.shape[: a.ndim - k])
    try:
        batch = np.broadcast_shapes(*batch_shapes)
    except ValueError:
        shapes = ", ".join(f"{n}{v.shape}" for n, v in zip(arrays, values, strict=True))
        raise InputError(f"batch dimensions do not broadcast: {shapes}") from None
    flat = [
        np.ascontiguousarray(np.broadcast_to(a, batch + trailing), dtype=np.float64).reshape(-1)
        for a, (_, trailing) in zip(values, arrays.values(), strict=True)
    ]
    return batch, flat


class KinematicModel:
    """A URDF kinematic tree with a floating base and a chosen, ordered set of joints.

    Build it with :meth:`from_urdf` or :meth:`from_urdf_string`. Joints not in ``joints`` are held
    at zero. The model is immutable and thread-safe; batched calls release the GIL and run in
    parallel.
    """

    def __init__(self, rust_model: _pinkp_kin.Model):
        self._rust = rust_model
        self._joint_names = tuple(rust_model.joint_names)
        self._link_names = tuple(rust_model.link_names)
        self._sensors = tuple(
            Sensor(name, kind, link, np.asarray(pose).reshape(4, 4))
            for name, kind, link, pose in rust_model.sensors
        )

    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike[str],
        joints: Sequence[str] | None = None,
        held: Mapping[str, float] | None = None,
    ) -> KinematicModel:
        """Loads a URDF file. ``joints`` orders the degrees of freedom (default: every movable
        joint in file order); the movable joints left out are held at zero, or at the positions
        of ``held`` (e.g. the joints a network does not predict, at their mean posture).

        Raises :class:`~pinkp.errors.UrdfFileNotFoundError`, :class:`~pinkp.errors.UrdfError`,
        :class:`~pinkp.errors.UnknownNameError` (a joint of ``joints`` is not in the file).
        """
        return cls(_pinkp_kin.Model.from_urdf_file(os.fspath(path), _names(joints), _held(held)))

    @classmethod
    def from_urdf_string(
        cls,
        text: str,
        joints: Sequence[str] | None = None,
        held: Mapping[str, float] | None = None,
    ) -> KinematicModel:
        """Like :meth:`from_urdf`, from URDF text."""
        return cls(_pinkp_kin.Model.from_urdf_string(text, _names(joints), _held(held)))

    @property
    def name(self) -> str:
        return self._rust.name

    @property
    def root_link(self) -> str:
        """The floating base link."""
        return self._rust.root_link

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The degrees of freedom, in the order of ``s`` and ``sdot``."""
        return self._joint_names

    @property
    def link_names(self) -> tuple[str, ...]:
        return self._link_names

    @property
    def dofs(self) -> int:
        return len(self._joint_names)

    @property
    def joint_limits(self) -> np.ndarray:
        """``(n, 2)`` float64: ``[lower, upper]`` position limit of each joint, in the order of
        :attr:`joint_names` (radians or metres; ``±inf`` for continuous joints and for joints
        without a ``<limit>`` element)."""
        return np.asarray(self._rust.joint_limits).reshape(self.dofs, 2)

    @property
    def sensors(self) -> tuple[Sensor, ...]:
        return self._sensors

    @property
    def warnings(self) -> tuple[str, ...]:
        """Non-fatal remarks about the URDF, e.g. ignored ``<mimic>`` tags."""
        return tuple(self._rust.warnings)

    def __repr__(self) -> str:
        return (
            f"KinematicModel(name={self.name!r}, root={self.root_link!r}, dofs={self.dofs}, "
            f"links={len(self._link_names)}, sensors={len(self._sensors)})"
        )

    def frame_indices(self, links: Links) -> list[int]:
        """Indices of links or sensor frames; raises :class:`~pinkp.errors.UnknownNameError`."""
        return self._rust.frame_indices(_names(links))

    @functools.cached_property
    def _structure(self) -> KinematicStructure:
        nodes, frames = self._rust.structure()
        k = len(nodes)
        structure = KinematicStructure(
            node_parent=np.array([-1 if n[0] is None else n[0] for n in nodes], np.int64),
            node_placement=np.array([n[1] for n in nodes], np.float64).reshape(k, 4, 4),
            node_revolute=np.array([n[2] for n in nodes], bool).reshape(k),
            node_axis=np.array([n[3] for n in nodes], np.float64).reshape(k, 3),
            node_dof=np.array([n[4] for n in nodes], np.int64).reshape(k),
            frame_node=np.array([-1 if f[0] is None else f[0] for f in frames], np.int64),
            frame_offset=np.array([f[1] for f in frames], np.float64).reshape(-1, 4, 4),
        )
        for a in vars(structure).values():
            a.flags.writeable = False
        return structure

    def structure(self) -> KinematicStructure:
        """The tree the kinematics walk (:class:`KinematicStructure`): read-only arrays,
        computed once."""
        return self._structure

    def _states(self, **arrays) -> tuple[tuple[int, ...], list[np.ndarray]]:
        n = self.dofs
        trailing = {"base_pose": (4, 4), "base_twist": (6,), "base_acceleration": (6,)}
        spec = {k: (v, trailing.get(k, (n,))) for k, v in arrays.items()}
        return _batched(**spec)

    def forward_kinematics(
        self, links: Links, base_pose, s, out: np.ndarray | None = None
    ) -> np.ndarray:
        """World poses of ``links``: ``(..., 4, 4), (..., n) -> (..., L, 4, 4)``; ``out``: see
        :meth:`forward_kinematics_and_jacobian`."""
        (poses,) = self._poses_and_jacobians(links, base_pose, s, {"poses": out})
        return poses

    def jacobian(self, links: Links, base_pose, s, out: np.ndarray | None = None) -> np.ndarray:
        """MIXED Jacobians: ``-> (..., L, 6, 6 + n)``, so that ``v_i = J_i ν`` with
        ``ν = (ṗ_B, ω_B, ṡ)``; ``out``: see :meth:`forward_kinematics_and_jacobian`."""
        (jacobians,) = self._poses_and_jacobians(links, base_pose, s, {"jacobians": out})
        return jacobians

    def forward_kinematics_and_jacobian(
        self,
        links: Links,
        base_pose,
        s,
        out: tuple[np.ndarray | None, np.ndarray | None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`forward_kinematics` and :meth:`jacobian` at once, ``(..., L, 4, 4)`` and
        ``(..., L, 6, 6 + n)``, from one forward kinematics pass per state.

        ``out = (poses, jacobians)`` (either may be None) gives arrays to write the results
        into, in place, and return: float64, C-contiguous, writeable, of exactly the result's
        shape, sharing no memory with the inputs or each other. Reusing them across calls saves
        allocating (and the kernel zeroing) fresh memory, the larger part of the time for
        Jacobians of big batches. Raises :class:`~pinkp.errors.InputError` for an unfit
        ``out``; after an error in the states, ``out`` may be partly written.
        """
        if out is None:
            out = (None, None)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise InputError(f"out must be a pair (poses, jacobians), got {type(out).__name__}")
        poses, jacobians = out
        arrays = {"poses": poses, "jacobians": jacobians}
        poses, jacobians = self._poses_and_jacobians(links, base_pose, s, arrays)
        return poses, jacobians

    def _poses_and_jacobians(
        self, links: Links, base_pose, s, out: dict[str, np.ndarray | None]
    ) -> list[np.ndarray]:
        """The results named in ``out`` (``"poses"``, ``"jacobians"``) from one Rust pass, each
        written into the array given, or into a new one where it is None."""
        frames = self.frame_indices(links)
        batch, (bp, q) = self._states(base_pose=base_pose, s=s)
        shapes = {
            "poses": (*batch, len(frames), 4, 4),
            "jacobians": (*batch, len(frames), 6, 6 + self.dofs),
        }
        arrays: dict[str, np.ndarray] = {}
        for name, given in out.items():
            arrays[name] = _output(f"out {name}", given, shapes[name], [bp, q, *arrays.values()])
        self._rust.poses_and_jacobians_into(
            frames, bp, q, **{name: a.reshape(-1) for name, a in arrays.items()}
        )
        return list(arrays.values())

    def link_twist(self, links: Links, base_pose, base_twist, s, sdot) -> np.ndarray:
        """MIXED twists ``(ṗ, ω)`` of ``links``: ``-> (..., L, 6)``. ``base_twist`` is
        ``(ṗ_B, ω_B)`` in the world frame."""
        frames = self.frame_indices(links)
        batch, (bp, bt, q, qd) = self._states(
            base_pose=base_pose, base_twist=base_twist, s=s, sdot=sdot
        )
        out = self._rust.twists(frames, bp, bt, q, qd)
        return out.reshape(*batch, len(frames), 6)

    def classical_acceleration(
        self, links: Links, base_pose, base_twist, base_acceleration, s, sdot, sddot
    ) -> np.ndarray:
        """Classical accelerations ``(p̈, ω̇) = J ν̇ + J̇ ν`` of ``links``: ``-> (..., L, 6)``.
        ``base_acceleration`` is ``(p̈_B, ω̇_B)`` in the world frame."""
        frames = self.frame_indices(links)
        batch, (bp, bt, ba, q, qd, qdd) = self._states(
            base_pose=base_pose,
            base_twist=base_twist,
            base_acceleration=base_acceleration,
            s=s,
            sdot=sdot,
            sddot=sddot,
        )
        out = self._rust.classical_accelerations(frames, bp, bt, ba, q, qd, qdd)
        return out.reshape(*batch, len(frames), 6)

    def pose_derivatives(self, links: Links, base_pose, s) -> tuple[np.ndarray, np.ndarray]:
        """``∂p/∂s`` ``(..., L, 3, n)`` and ``∂R/∂s`` ``(..., L, 3, 3, n)``."""
        frames = self.frame_indices(links)
        batch, (bp, q) = self._states(base_pose=base_pose, s=s)
        dp, dr = self._rust.pose_derivatives(frames, bp, q)
        shape = (*batch, len(frames))
        return dp.reshape(*shape, 3, self.dofs), dr.reshape(*shape, 3, 3, self.dofs)

    def twist_derivatives(
        self, links: Links, base_pose, base_twist, s, sdot
    ) -> tuple[np.ndarray, np.ndarray]:
        """``∂v/∂s`` and ``∂v/∂ṡ`` of the MIXED twists, each ``(..., L, 6, n)``."""
        frames = self.frame_indices(links)
        batch, (bp, bt, q, qd) = self._states(
            base_pose=base_pose, base_twist=base_twist, s=s, sdot=sdot
        )
        dvs, dvsd = self._rust.twist_derivatives(frames, bp, bt, q, qd)
        shape = (*batch, len(frames), 6, self.dofs)
        return dvs.reshape(shape), dvsd.reshape(shape)

    def poses_vjp(self, links: Links, base_pose, s, grad_pos, grad_rot) -> np.ndarray:
        """Gradient on ``s`` ``(..., n)`` given gradients on link positions ``(..., L, 3)`` and
        rotations ``(..., L, 3, 3)``: ``Σ_i (∂p_i/∂s)ᵀ g_p + (∂R_i/∂s)ᵀ g_R``."""
        frames = self.frame_indices(links)
        n_links, n = len(frames), self.dofs
        batch, (bp, q, gp, gr) = _batched(
            base_pose=(base_pose, (4, 4)),
            s=(s, (n,)),
            grad_pos=(grad_pos, (n_links, 3)),
            grad_rot=(grad_rot, (n_links, 3, 3)),
        )
        return self._rust.poses_vjp(frames, bp, q, gp, gr).reshape(*batch, n)

    def twists_vjp(
        self, links: Links, base_pose, base_twist, s, sdot, grad_twist
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gradients on ``s`` and ``sdot`` (each ``(..., n)``) given gradients on the twists
        ``(..., L, 6)``."""
        frames = self.frame_indices(links)
        n_links, n = len(frames), self.dofs
        batch, (bp, bt, q, qd, g) = _batched(
            base_pose=(base_pose, (4, 4)),
            base_twist=(base_twist, (6,)),
            s=(s, (n,)),
            sdot=(sdot, (n,)),
            grad_twist=(grad_twist, (n_links, 6)),
        )
        gs, gsd = self._rust.twists_vjp(frames, bp, bt, q, qd, g)
        return gs.reshape(*batch, n), gsd.reshape(*batch, n)

    def inverse_kinematics(
        self,
        frames: Links,
        positions=None,
        orientations=None,
        position_weights=1.0,
        orientation_weights=1.0,
        base_pose=None,
        initial_s=None,
        initial_base_pose=None,
        regularization: float = 1e-4,
        max_iterations: int = 50,
        tolerance: float = 1e-10,
    ) -> IkResult:
        """Joint positions (and base poses) that best place ``frames`` on world targets.

        Each time step minimises ``Σ_l w_p |p*_l - p_l|² + w_o |log(R*_l R_lᵀ)|² + μ |q ⊖ q_prev|²``
        by Levenberg–Marquardt in Rust, within the joint limits (:attr:`joint_limits`). Weights
        multiply squared errors (metres, radians); the orientation error is the world-frame
        rotation vector of ``R* Rᵀ``. ``μ = regularization`` pulls towards the previous time
        step's solution ``q_prev`` (base position, base rotation angle and joints), so degrees
        of freedom the targets do not determine stay where they were instead of drifting; it
        makes the determined ones lag by about ``μ/σ²`` of their motion per step (``σ²`` their
        curvature in the cost); a tiny ``μ`` (1e-9) tracks fully determined motion exactly,
        ``0`` leaves undetermined ones to the adaptive damping alone. The first step of a sequence
        has no previous solution and is not pulled. The base update is ``p_B += Δp``,
        ``R_B = exp(Δω) R_B`` (MIXED). Time steps are warm-started in order; sequences run in
        parallel (GIL released). It is a local method: a sequence's first step must start in
        the basin of its solution (everyday poses from the zero pose do, with the default base).

        Shapes (``...`` = independent sequences, ``T`` = time, ``L = len(frames)``):

        - ``positions``: ``(..., T, L, 3)``; ``orientations``: ``(..., T, L, 3, 3)``; at least one.
        - ``position_weights`` / ``orientation_weights``: ``>= 0``, broadcastable to
          ``(..., T, L)``. Weight 0 switches a target off (a missing marker); NaN targets are
          allowed only there.
        - ``base_pose``: ``(..., T, 4, 4)`` known base poses, then not solved; ``None`` solves
          the base too.
        - ``initial_s``: ``(..., n)`` start of each sequence's first step (default zeros),
          projected onto the limits. ``initial_base_pose``: ``(..., 4, 4)`` (default: the rigid
          alignment of the frames at ``initial_s`` onto the first step's targets).
        - ``max_iterations`` bounds the steps tried (accepted or rejected) per time step; a time
          step has converged when a step moves no coordinate by more than ``tolerance`` (m or
          rad) or an accepted step lowers the cost by at most ``tolerance · (1 + cost)``.

        Raises :class:`~pinkp.errors.UnknownNameError` for an unknown frame and
        :class:`~pinkp.errors.InputError` for wrong shapes, negative or non-finite weights,
        non-finite weighted targets, orientations that are not rotations, base poses that are
        not rigid transforms, or options out of range.
        """
        names = _names(frames)
        indices = self.frame_indices(names)
        n_frames, n = len(indices), self.dofs
        if positions is None and orientations is None:
            raise InputError("inverse_kinematics needs positions, orientations or both")
        given = {
            "positions": (positions, (n_frames, 3)),
            "orientations": (orientations, (n_frames, 3, 3)),
            "base_pose": (base_pose, (4, 4)),
        }
        given = {k: v for k, v in given.items() if v[0] is not None}
        batch_t, flat = _batched(**given)
        arrays = dict(zip(given, flat, strict=True))
        if not batch_t:
            raise InputError(
                "the targets need a time axis: positions (..., T, L, 3), orientations "
                "(..., T, L, 3, 3)"
            )
        batch, steps = batch_t[:-1], batch_t[-1]
        sequences = int(np.prod(batch, dtype=np.int64))
        weight_args = {"positions": position_weights, "orientations": orientation_weights}
        weights = {
            k: _broadcast(f"{k[:-1]}_weights", w, (*batch_t, n_frames))
            for k, w in weight_args.items()
            if k in arrays
        }
        initial = {
            "initial_s": (initial_s, (*batch, n)),
            "initial_base_pose": (initial_base_pose, (*batch, 4, 4)),
        }
        initial = {
            k: None if v is None else _broadcast(k, v, shape) for k, (v, shape) in initial.items()
        }
        if not (isinstance(max_iterations, int | np.integer) and max_iterations >= 0):
            raise InputError(f"max_iterations must be an integer >= 0, got {max_iterations!r}")
        options = {"regularization": regularization, "tolerance": tolerance}
        for name, value in options.items():
            if not isinstance(value, int | float | np.integer | np.floating):
                raise InputError(f"{name} must be a number, got {value!r}")
        s, base, res_p, res_o, iterations, converged = self._rust.inverse_kinematics(
            indices,
            sequences,
            steps,
            arrays.get("positions"),
            weights.get("positions"),
            arrays.get("orientations"),
            weights.get("orientations"),
            arrays.get("base_pose"),
            initial["initial_s"],
            initial["initial_base_pose"],
            float(regularization),
            int(max_iterations),
            float(tolerance),
        )
        return IkResult(
            s=s.reshape(*batch_t, n),
            base_pose=base.reshape(*batch_t, 4, 4),
            position_residual=res_p.reshape(*batch_t, n_frames),
            orientation_residual=res_o.reshape(*batch_t, n_frames),
            iterations=iterations.astype(np.int64).reshape(batch_t),
            converged=converged.reshape(batch_t),
        )


def refinement_model(
    urdf: str | os.PathLike[str],
    joints: Sequence[str],
    held: Mapping[str, float],
    context_links: Sequence[str] = (),
) -> KinematicModel:
    """A person's model for the run-time refinement: ``joints`` the degrees of freedom, every
    other joint of the URDF held at its ``held`` position (a network's
    :attr:`~pinkp.nets.WindowNet.held_joints`, the training data's mean posture; zero for
    joints ``held`` does not name; names the URDF lacks are not this person's joints).

    ``context_links``: the other joints that move any of these links (e.g. the spine and
    shoulder girdle for a forearm) are degrees of freedom too, after ``joints`` in URDF
    order: the refinement's context joints, solved from their ``held`` prior with the
    predicted ones (:func:`context_prior`; the Rust core's ``refine`` module docs say why)."""
    full = KinematicModel.from_urdf(urdf)
    movable = set(full.joint_names) - set(joints)
    context = [j for j in moving_joints(full, context_links) if j in movable]
    return KinematicModel.from_urdf(
        urdf,
        joints=[*joints, *context],
        held={j: q for j, q in held.items() if j in movable and j not in context},
    )


def moving_joints(model: KinematicModel, links: Sequence[str]) -> list[str]:
    """The degrees of freedom of ``model`` between its base and any of ``links`` (the joints
    whose motion moves one of them), in ``model``'s order."""
    structure = model.structure()
    dofs: set[int] = set()
    for frame in model.frame_indices(links):
        node = int(structure.frame_node[frame])
        while node >= 0:
            dofs.add(int(structure.node_dof[node]))
            node = int(structure.node_parent[node])
    return [j for i, j in enumerate(model.joint_names) if i in dofs]


def context_prior(model: KinematicModel, joints: Sequence[str], held: Mapping[str, float]):
    """The prior positions of ``model``'s context joints (its degrees of freedom after
    ``joints``, which must lead them): their ``held`` positions, zero where it names none."""
    n = len(joints)
    if tuple(model.joint_names[:n]) != tuple(joints):
        raise InputError("the model's first joints must be the predicted joints, in order")
    return [float(held.get(j, 0.0)) for j in model.joint_names[n:]]


def _held(held: Mapping[str, float] | None) -> list[tuple[str, float]] | None:
    """``held`` as the Rust core takes it: ``(joint, position)`` pairs."""
    if held is None:
        return None
    try:
        return [(str(name), float(q)) for name, q in dict(held).items()]
    except (TypeError, ValueError) as e:
        raise InputError(f"held must map joint names to positions: {e}") from None


def _names(links: Links | None) -> list[str] | None:
    if links is None:
        return None
    if isinstance(links, str):
        return [links]
    names = list(links)
    if not all(isinstance(x, str) for x in names):
        raise InputError(f"names must be strings, got {names!r}")
    return names


# --------------------------------------------------------------------------------------------
# torch autograd ops. Forward and backward run in Rust on host memory (float64); tensors on
# other devices or in float32 are converted there and back. Gradients flow to ``s`` and ``sdot``
# only: the base pose and twist are measured quantities (docs/design.md §5), treated as constants.


def _to_numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().to(device="cpu", dtype=torch.float64).contiguous().numpy()


def _like(a: np.ndarray, ref: torch.Tensor) -> torch.Tensor:
    return torch.from_numpy(a).to(device=ref.device, dtype=ref.dtype)


def _floating_dtype(*tensors: torch.Tensor) -> torch.dtype:
    """The promoted dtype of the inputs, or the default float dtype if none is floating."""
    dtype = functools.reduce(torch.promote_types, (t.dtype for t in tensors))
    return dtype if dtype.is_floating_point else torch.get_default_dtype()


class _LinkPoses(torch.autograd.Function):
    @staticmethod
    def forward(ctx, model: KinematicModel, links: list[str], base_pose, s):
        T = model.forward_kinematics(links, _to_numpy(base_pose), _to_numpy(s))
        ctx.model, ctx.links = model, links
        ctx.save_for_backward(base_pose, s)
        return _like(np.ascontiguousarray(T[..., :3, 3]), s), _like(
            np.ascontiguousarray(T[..., :3, :3]), s
        )

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_p, grad_r):
        base_pose, s = ctx.saved_tensors
        batch, n_links = s.shape[:-1], len(ctx.links)
        gp = np.zeros((*batch, n_links, 3)) if grad_p is None else _to_numpy(grad_p)
        gr = np.zeros((*batch, n_links, 3, 3)) if grad_r is None else _to_numpy(grad_r)
        grad_s = ctx.model.poses_vjp(ctx.links, _to_numpy(base_pose), _to_numpy(s), gp, gr)
        return None, None, None, _like(grad_s, s)


class _LinkTwists(torch.autograd.Function):
    @staticmethod
    def forward(ctx, model: KinematicModel, links: list[str], base_pose, base_twist, s, sdot):
        arrays = [_to_numpy(t) for t in (base_pose, base_twist, s, sdot)]
        v = model.link_twist(links, *arrays)
        ctx.model, ctx.links = model, links
        ctx.save_for_backward(base_pose, base_twist, s, sdot)
        return _like(v, sdot)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_v):
        base_pose, base_twist, s, sdot = ctx.saved_tensors
        arrays = [_to_numpy(t) for t in (base_pose, base_twist, s, sdot)]
        gs, gsd = ctx.model.twists_vjp(ctx.links, *arrays, _to_numpy(grad_v))
        return None, None, None, None, _like(gs, s), _like(gsd, sdot)


def _expand(model: KinematicModel, **tensors: torch.Tensor) -> list[torch.Tensor]:
    """Broadcasts leading batch dims (expand keeps autograd's sum over broadcast dims right)."""
    trailing = {"base_pose": 2, "base_twist": 1, "s": 1, "sdot": 1}
    for name, t in tensors.items():
        if not isinstance(t, torch.Tensor):
            raise InputError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    for name in ("s", "sdot"):
        if name in tensors and tensors[name].shape[-1:] != (model.dofs,):
            shape = tuple(tensors[name].shape)
            raise InputError(f"{name} must have shape (..., {model.dofs}), got {shape}")
    try:
        batch = torch.broadcast_shapes(
            *(t.shape[: t.ndim - trailing[k]] for k, t in tensors.items())
        )
    except RuntimeError:
        shapes = ", ".join(f"{k}{tuple(t.shape)}" for k, t in tensors.items())
        raise InputError(f"batch dimensions do not broadcast: {shapes}") from None
    dtype = _floating_dtype(*tensors.values())
    return [
        t.to(dtype).expand(*batch, *t.shape[t.ndim - trailing[k] :]) for k, t in tensors.items()
    ]


def link_poses(
    model: KinematicModel, links: Links, base_pose: torch.Tensor, s: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable (in ``s``) link positions ``(..., L, 3)`` and rotations ``(..., L, 3, 3)``.

    ``base_pose`` is ``(..., 4, 4)`` and ``s`` is ``(..., n)``; leading dims broadcast.
    The backward pass is the Rust vector-Jacobian product (no Jacobian is materialised).
    """
    names = _names(links)
    model.frame_indices(names)  # fail early, with the offending name
    base_pose, s = _expand(model, base_pose=base_pose, s=s)
    return _LinkPoses.apply(model, names, base_pose, s)


def link_twists(
    model: KinematicModel,
    links: Links,
    base_pose: torch.Tensor,
    base_twist: torch.Tensor,
    s: torch.Tensor,
    sdot: torch.Tensor,
) -> torch.Tensor:
    """Differentiable (in ``s`` and ``sdot``) MIXED link twists ``(ṗ, ω)``: ``(..., L, 6)``."""
    names = _names(links)
    model.frame_indices(names)
    tensors = _expand(model, base_pose=base_pose, base_twist=base_twist, s=s, sdot=sdot)
    return _LinkTwists.apply(model, names, *tensors)


class _PhysicsLoss(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx, models, links, model_index, with_twists, base_pose, base_twist, s, sdot, *targets
    ):
        arrays = [_to_numpy(t).reshape(-1) for t in (base_pose, base_twist, s, sdot, *targets)]
        fk, dk, gs_fk, gs_dk, gsd_dk = _pinkp_kin.physics_loss(
            [m._rust for m in models],
            [m.frame_indices(links) for m in models],
            model_index,
            *arrays,
            with_twists,
        )
        shape = s.shape
        ctx.grads = [_like(g.reshape(shape), s) for g in (gs_fk, gs_dk, gsd_dk)]
        return _like(np.array(fk.sum()), s), _like(np.array(dk.sum()), s)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_fk, grad_dk):
        gs_fk, gs_dk, gsd_dk = ctx.grads
        grad_s, grad_sdot = grad_fk * gs_fk + grad_dk * gs_dk, grad_dk * gsd_dk
        return (None,) * 6 + (grad_s, grad_sdot) + (None,) * 5


def loss_target(
    name: str, t: object, trailing: tuple[int, ...], batch: Sequence[int]
) -> torch.Tensor:
    """A target or weight of :func:`physics_loss` (the Rust op's and the torch one's): ``t``
    checked to be a tensor ending in the dims ``trailing``, expanded to ``(*batch,
    *trailing)``; :class:`~pinkp.errors.InputError` naming it otherwise."""
    if not isinstance(t, torch.Tensor) or tuple(t.shape[t.ndim - len(trailing) :]) != trailing:
        raise InputError(f"{name} must be a tensor of shape (..., {', '.join(map(str, trailing))})")
    try:
        return t.expand(*batch, *trailing)
    except RuntimeError:
        raise InputError(
            f"{name} of shape {tuple(t.shape)} does not broadcast to the batch {tuple(batch)}"
        ) from None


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
    """The weighted squared errors of link poses and twists, summed over states and links:
    ``(Σ w (|p - p*|² + |R - R*|²_F), Σ u |v - v*|²)``, differentiable in ``s`` and ``sdot``.

    The same numbers as :func:`link_poses` and :func:`link_twists` followed by the squared
    errors, in one Rust pass per state for the value and the gradient together (the
    physics-informed losses of training). Shapes: ``(..., 4, 4)``, ``(..., 6)``, ``(..., n)``,
    ``(..., n)``, targets ``(..., L, 3)``, ``(..., L, 3, 3)``, ``(..., L, 6)``, weights
    ``(..., L)``; ``target_twist = twist_weight = None`` skips the twist term. With several
    models (e.g. one per subject, all with the same joints), ``model_index`` ``(...)`` picks
    each state's.
    """
    models = [model] if isinstance(model, KinematicModel) else list(model)
    if not models or any(m.joint_names != models[0].joint_names for m in models):
        raise InputError("physics_loss needs models with the same joints")
    names = _names(links)
    for m in models:
        m.frame_indices(names)
    with_twists = target_twist is not None
    n_links = len(names)
    if not with_twists:
        target_twist = s.new_zeros(*s.shape[:-1], n_links, 6)
        twist_weight = s.new_zeros(*s.shape[:-1], n_links)
    tensors = dict(base_pose=base_pose, base_twist=base_twist, s=s, sdot=sdot)
    expanded = _expand(models[0], **tensors)
    batch = expanded[2].shape[:-1]
    shapes = {
        "target_pos": (target_pos, (n_links, 3)),
        "target_rot": (target_rot, (n_links, 3, 3)),
        "target_twist": (target_twist, (n_links, 6)),
        "pose_weight": (pose_weight, (n_links,)),
        "twist_weight": (twist_weight, (n_links,)),
    }
    targets = [
        loss_target(name, t, trailing, batch).detach() for name, (t, trailing) in shapes.items()
    ]
    index = None
    if model_index is not None:
        index = model_index.detach().expand(batch).reshape(-1).cpu().tolist()
    elif len(models) > 1:
        raise InputError("model_index is needed with several models")
    return _PhysicsLoss.apply(models, names, index, with_twists, *expanded, *targets)
