"""The synthesiser: synthetic people walking the seven tasks, their simulated IMUs, written as
datasets (docs/data.md).

- :mod:`pinkp.synth.generate` — ``python -m pinkp.synth``: the default dataset
- :mod:`pinkp.synth.motion`, :mod:`pinkp.synth.legs`, :mod:`pinkp.synth.locomotion` — the tasks,
  the pelvis path and the legs on their footprints
- :mod:`pinkp.synth.smooth` — C2-smooth building blocks with exact time derivatives
- :mod:`pinkp.synth.trajectory` — filtered, resampled trajectories with exact derivatives
- :mod:`pinkp.synth.imu` — IMU signals from the kinematics, and the noise model
- :mod:`pinkp.synth.sequence` — the columns of one sequence (synthetic and imported alike)
- :mod:`pinkp.synth.figures` — the gait figure of docs/
"""
