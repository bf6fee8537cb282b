"""The parts of the online loop that run next to live sensors: turning raw IMU signals into the
network's inputs (:mod:`pinkp.runtime.calibration`) and, around it, the predict -> refine ->
buffer loop."""
