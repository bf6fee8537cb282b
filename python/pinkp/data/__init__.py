"""Data: synthetic motion and IMU simulation, parquet I/O (DESIGN §4) and training windows.

- :mod:`pinkp.data.synth` — ``python -m pinkp.data.synth``, the default dataset
- :mod:`pinkp.data.motion`, :mod:`pinkp.data.locomotion` — the seven tasks, foot-pinned base
- :mod:`pinkp.data.imu` — IMU signals from the kinematics, and the noise model
- :mod:`pinkp.data.schema` — columns, parquet files, manifest
- :mod:`pinkp.data.folders` — which output folders may be written, and atomic publishing
- :mod:`pinkp.data.windows` — :class:`WindowDataset` over one or several dataset folders,
  normalisation statistics
"""

from pinkp.data.windows import LOSS_LINKS, Normalization, WindowDataset

__all__ = ["LOSS_LINKS", "Normalization", "WindowDataset"]
