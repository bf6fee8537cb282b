"""The online loop next to live sensors: :class:`Stream` (predict -> refine -> buffer, with
the Rust network and Clarabel refinement), the measured velocities it refines against
(:mod:`pinkp.runtime.measure`) and the calibration that turns raw IMU signals into the
network's inputs (:mod:`pinkp.runtime.calibration`). ``python -m pinkp.runtime`` replays a
recording through a stream."""

from pinkp.runtime.refine import RefineKind, RefineStatus
from pinkp.runtime.stream import Prediction, Stream

__all__ = ["Prediction", "RefineKind", "RefineStatus", "Stream"]
