"""The importers: real motion-capture recordings (BVH, Xsens MVNX) retargeted onto the human
model and written as datasets, with simulated or recorded IMUs (docs/data.md).

- :mod:`pinkp.mocap.importer` — ``python -m pinkp.mocap {bvh,mvnx}``
- :mod:`pinkp.mocap.bvh`, :mod:`pinkp.mocap.mvnx` — the file readers
- :mod:`pinkp.mocap.skeletons` — which recorded joint is which model segment
- :mod:`pinkp.mocap.retarget` — recorded segment poses -> model joint trajectories (IK)
"""
