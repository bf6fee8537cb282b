"""Kinematics demo: ``python -m pinkp.demo [--urdf PATH] [--states N]``.

Loads a human URDF (default: the shipped ``urdf/human_66dof.urdf``) with the paper's 31-joint
selection, prints the world poses of the five IMU
links at a random state, and times the batched algorithms.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from pinkp.body import IMU_LINKS, PAPER_JOINTS
from pinkp.kinematics import KinematicModel
from pinkp.resources import default_urdf
from pinkp.rotations import exp_so3


def _random_states(rng: np.random.Generator, count: int, dofs: int):
    H = np.tile(np.eye(4), (count, 1, 1))
    H[:, :3, :3] = exp_so3(rng.normal(size=(count, 3)))
    H[:, :3, 3] = rng.normal(size=(count, 3))
    return (
        H,
        rng.uniform(-1, 1, (count, dofs)),
        rng.normal(size=(count, 6)),
        rng.normal(size=(count, dofs)),
    )


def _time(fn, repeats: int = 5) -> float:
    fn()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--urdf", type=Path, default=None, help="default: urdf/human_66dof.urdf")
    parser.add_argument("--states", type=int, default=4096)
    args = parser.parse_args(argv)

    model = KinematicModel.from_urdf(args.urdf or default_urdf(), PAPER_JOINTS)
    print(model)
    rng = np.random.default_rng(0)
    H, s, vb, sdot = _random_states(rng, args.states, model.dofs)
    links = list(IMU_LINKS)
    T = model.forward_kinematics(links, np.eye(4), s[0])
    np.set_printoptions(precision=4, suppress=True)
    print("\nIMU link poses at a random joint state (base at the origin):")
    for name, pose in zip(links, T, strict=True):
        print(f"  {name:14s} p = {pose[:3, 3]}  R row 0 = {pose[0, :3]}")

    print(f"\nbatched over {args.states} states, {len(links)} links (best of 5):")
    timings = {
        "forward_kinematics": lambda: model.forward_kinematics(links, H, s),
        "jacobian": lambda: model.jacobian(links, H, s),
        "link_twist": lambda: model.link_twist(links, H, vb, s, sdot),
    }
    for name, fn in timings.items():
        seconds = _time(fn)
        print(f"  {name:20s} {seconds * 1e3:8.2f} ms  ({seconds / args.states * 1e6:.3f} µs/state)")


if __name__ == "__main__":
    main()
