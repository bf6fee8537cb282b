"""Data: synthetic motion, imported recordings, IMU simulation, parquet I/O (DESIGN §4) and
training windows.

- :mod:`pinkp.data.synth` — ``python -m pinkp.data.synth``, the default dataset
- :mod:`pinkp.data.motion`, :mod:`pinkp.data.legs`, :mod:`pinkp.data.locomotion` — the seven
  tasks, the pelvis path and the legs on their footprints
- :mod:`pinkp.data.importer` — ``python -m pinkp.data.importer {bvh,mvnx}``: real recordings
  as datasets, through :mod:`pinkp.data.bvh`, :mod:`pinkp.data.mvnx`,
  :mod:`pinkp.data.skeletons` and :mod:`pinkp.data.retarget`
- :mod:`pinkp.data.trajectory` — filtered, resampled trajectories with exact derivatives
- :mod:`pinkp.data.columns` — the columns of one sequence (synthetic and imported alike)
- :mod:`pinkp.data.imu` — IMU signals from the kinematics, and the noise model
- :mod:`pinkp.data.schema` — columns, parquet files, manifest
- :mod:`pinkp.data.folders` — which output folders may be written, and atomic publishing
- :mod:`pinkp.data.windows` — :class:`WindowDataset` over one or several dataset folders,
  normalisation statistics
"""

from pinkp.data.windows import Normalization, WindowDataset

__all__ = ["Normalization", "WindowDataset"]
