"""Type stubs of the Rust extension (crates/pinkp_kin/src/python/). Arrays are flat,
C-contiguous float64; `pinkp.kinematics.KinematicModel` does the shaping."""

import enum
from typing import TypedDict

import numpy as np
import numpy.typing as npt

_F64 = npt.NDArray[np.float64]

class Model:
    @staticmethod
    def from_urdf_string(
        text: str,
        joints: list[str] | None = None,
        held: list[tuple[str, float]] | None = None,
    ) -> Model: ...
    @staticmethod
    def from_urdf_file(
        path: str,
        joints: list[str] | None = None,
        held: list[tuple[str, float]] | None = None,
    ) -> Model: ...
    @property
    def name(self) -> str: ...
    @property
    def root_link(self) -> str: ...
    @property
    def joint_names(self) -> list[str]: ...
    @property
    def link_names(self) -> list[str]: ...
    @property
    def dofs(self) -> int: ...
    @property
    def joint_limits(self) -> _F64:
        """``2n`` numbers: ``[lower, upper]`` per joint (``±inf`` when unbounded)."""
    @property
    def warnings(self) -> list[str]: ...
    @property
    def sensors(self) -> list[tuple[str, str, str, list[float]]]: ...
    def structure(
        self,
    ) -> tuple[
        list[tuple[int | None, list[float], bool, list[float], int]],
        list[tuple[int | None, list[float]]],
    ]:
        """``(nodes, frames)``: per node (one per degree of freedom, parents first) ``(parent
        node or None for the base, row-major 4x4 placement (16) in the parent's frame,
        revolute, axis (3), index in s)``; per frame (links, then sensors) ``(node or None,
        row-major 4x4 offset (16) in the node's frame)``. See
        ``pinkp.kinematics.KinematicStructure``."""
    def frame_indices(self, names: list[str]) -> list[int]: ...
    def poses_and_jacobians_into(
        self,
        frames: list[int],
        base_pose: _F64,
        s: _F64,
        poses: _F64 | None = None,
        jacobians: _F64 | None = None,
    ) -> None:
        """Writes ``N*L*16`` poses and/or ``N*L*6*(6+n)`` Jacobians in place, one FK pass per
        state."""
    def twists(
        self, frames: list[int], base_pose: _F64, base_twist: _F64, s: _F64, sdot: _F64
    ) -> _F64: ...
    def classical_accelerations(
        self,
        frames: list[int],
        base_pose: _F64,
        base_twist: _F64,
        base_acceleration: _F64,
        s: _F64,
        sdot: _F64,
        sddot: _F64,
    ) -> _F64: ...
    def pose_derivatives(
        self, frames: list[int], base_pose: _F64, s: _F64
    ) -> tuple[_F64, _F64]: ...
    def twist_derivatives(
        self, frames: list[int], base_pose: _F64, base_twist: _F64, s: _F64, sdot: _F64
    ) -> tuple[_F64, _F64]: ...
    def poses_vjp(
        self, frames: list[int], base_pose: _F64, s: _F64, grad_pos: _F64, grad_rot: _F64
    ) -> _F64: ...
    def twists_vjp(
        self,
        frames: list[int],
        base_pose: _F64,
        base_twist: _F64,
        s: _F64,
        sdot: _F64,
        grad_twist: _F64,
    ) -> tuple[_F64, _F64]: ...
    def inverse_kinematics(
        self,
        frames: list[int],
        sequences: int,
        steps: int,
        positions: _F64 | None,
        position_weights: _F64 | None,
        orientations: _F64 | None,
        orientation_weights: _F64 | None,
        base_pose: _F64 | None,
        initial_s: _F64 | None,
        initial_base_pose: _F64 | None,
        regularization: float,
        max_iterations: int,
        tolerance: float,
    ) -> tuple[_F64, _F64, _F64, _F64, npt.NDArray[np.uint32], npt.NDArray[np.bool_]]:
        """``(s, base_pose, position_residual, orientation_residual, iterations, converged)``,
        flat in (sequence, step, frame) order."""

def physics_loss(
    models: list[Model],
    frames: list[list[int]],
    model_of_state: list[int] | None,
    base_pose: _F64,
    base_twist: _F64,
    s: _F64,
    sdot: _F64,
    target_pos: _F64,
    target_rot: _F64,
    target_twist: _F64,
    pose_weight: _F64,
    twist_weight: _F64,
    with_twists: bool,
) -> list[_F64]:
    """``[fk (N), dk (N), grad_s_fk (N*n), grad_s_dk (N*n), grad_sdot_dk (N*n)]``."""

# -- run time (crates/pinkp_kin/src/python/runtime.rs) ----------------------------------------

_F32 = npt.NDArray[np.float32]
_Layer = tuple[_F32, _F32]

class RefineSpec(TypedDict):
    """``pinkp.runtime.refine.refine_options``' dict."""

    frames: list[str]
    epsilon: list[float]
    position_weight: list[float] | None
    velocity_weight: list[float] | None
    relinearizations: int
    tolerance: float

DEFAULT_TOLERANCE: float

class StepKind(enum.Enum):
    """What became of a step's first predicted state (``pinkp.runtime.RefineKind`` maps it)."""

    Predicted = 0
    Solved = 1
    Fallback = 2

#: ``(kind, reason)``: the reason is Clarabel's status on a fallback, else empty.
_Status = tuple[StepKind, str]

class Refiner:
    def __init__(self, model: Model, refine: RefineSpec) -> None: ...
    @property
    def iterations(self) -> int:
        """Clarabel's interior-point iterations in the last ``refine``."""
    def refine(
        self,
        base_pose_: _F64,
        base_twist: _F64,
        s: _F64,
        sdot: _F64,
        link_velocity: _F64,
        mask: _F64,
    ) -> tuple[_F64, _F64, _Status]:
        """``(s, sdot, (kind, reason))``; kind ``Solved`` or ``Fallback``."""

def refine_states(
    model: Model,
    refine: RefineSpec,
    base_pose: _F64,
    base_twist: _F64,
    s: _F64,
    sdot: _F64,
    link_velocity: _F64,
    mask: _F64,
) -> tuple[_F64, _F64, list[_Status]]: ...

class Network:
    def __init__(
        self,
        window: int,
        imus: int,
        joints: int,
        horizon: int,
        use_buffer: bool,
        clip: float,
        ood_k: float,
        standardize: list[_Layer],
        inputs: list[_Layer],
        trunk: list[_Layer],
        parts: list[tuple[_Layer, _Layer, list[int]]],
        precision: str = "float32",
        gate: _Layer | None = None,
    ) -> None: ...
    def forward(
        self, acc: _F64, ori: _F64, s_buffer: _F64, sdot_buffer: _F64
    ) -> tuple[_F64, _F64, float]:
        """``(s, sdot, ood)``, s and ṡ horizon x n flat."""

class StreamCore:
    def __init__(
        self,
        model: Model,
        network: Network | None,
        window: int,
        imus: int,
        joints: int,
        horizon: int,
        refine: RefineSpec | None = None,
    ) -> None: ...
    def reset(self, s: _F64, sdot: _F64) -> None: ...
    def push_imu(self, acc: _F64, ori: _F64) -> None: ...
    def window(self) -> list[_F64]: ...
    def advance(
        self,
        prediction: tuple[_F64, _F64] | None = None,
        base_pose: _F64 | None = None,
        base_twist: _F64 | None = None,
        link_velocity: _F64 | None = None,
        mask: _F64 | None = None,
        imu: tuple[_F64, _F64] | None = None,
    ) -> tuple[_F64, _F64, _Status, float]:
        """``(s, sdot, (kind, reason), ood)``; kind ``Predicted``, ``Solved`` or ``Fallback``."""
    def bridge(self, missing: int) -> None: ...

class StillSpec(TypedDict):
    parts: list[tuple[list[int], list[int]]]
    angular_rate: float
    acceleration: float
    dt: float

def still_held(acc: _F64, ori: _F64, imus: int, joints: int, still: StillSpec) -> list[bool]: ...
def closed_loop_sequences(
    model: Model,
    network: Network,
    sequences: list[list[_F64]],
    keep: list[int],
    refine: RefineSpec | None = None,
) -> list[tuple[_F64, _F64, int]]: ...
