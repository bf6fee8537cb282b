"""The standardisation of the network inputs: mean and standard deviation of the IMU and joint
columns over a dataset's training split, as the networks and checkpoints carry it.

Its own module (numpy only) so that the networks, the checkpoint and the run time read it
without the dataset layer (:mod:`pinkp.dataset.windows` computes the statistics)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pinkp import columns
from pinkp.errors import DatasetError

STD_FLOORS = {"acc": 0.5, "ori": 0.05, "s": 0.1, "sdot": 1.0}


@dataclass
class Normalization:
    """Mean and standard deviation (floored at :data:`STD_FLOORS`) of the four network
    inputs."""

    acc: tuple[np.ndarray, np.ndarray]  # (5, 3)
    ori: tuple[np.ndarray, np.ndarray]  # (5, 9)
    s: tuple[np.ndarray, np.ndarray]  # (n,)
    sdot: tuple[np.ndarray, np.ndarray]  # (n,)

    @staticmethod
    def from_statistics(
        stats: Mapping, joints: Sequence[str], imu_links: Sequence[str]
    ) -> Normalization:
        def pick(kind, names, shape):
            missing = [c for c in names if c not in stats]
            if missing:
                raise DatasetError(f"the normalisation statistics lack the columns {missing}")
            mean = np.array([stats[c]["mean"] for c in names]).reshape(shape)
            floor = STD_FLOORS[kind]
            std = np.array([max(stats[c]["std"] or 0.0, floor) for c in names]).reshape(shape)
            return mean, std

        acc = [c for link in imu_links for c in columns.imu_columns(link)["acc"]]
        ori = [c for link in imu_links for c in columns.imu_columns(link)["R"]]
        n = len(joints)
        return Normalization(
            acc=pick("acc", acc, (len(imu_links), 3)),
            ori=pick("ori", ori, (len(imu_links), 9)),
            s=pick("s", columns.joint_columns(joints, "s"), (n,)),
            sdot=pick("sdot", columns.joint_columns(joints, "sdot"), (n,)),
        )

    def as_dict(self) -> dict[str, list]:
        return {k: [v[0].tolist(), v[1].tolist()] for k, v in vars(self).items()}

    @staticmethod
    def from_dict(d: dict) -> Normalization:
        return Normalization(**{k: (np.asarray(v[0]), np.asarray(v[1])) for k, v in d.items()})


def held_posture(statistics: Mapping[str, Mapping], joints: Sequence[str]) -> dict[str, float]:
    """The mean position of every joint in ``statistics`` (its ``s/`` columns) that is not in
    ``joints``: the posture in which the run-time refinement holds the joints a network does
    not predict (:func:`pinkp.kinematics.refinement_model`). Measured link orientations are
    compared with the model's: with those joints at zero instead, the forearms' chains (spine,
    shoulder blades, elbow roll) are 7–25 deg off on the synthetic and real recordings, at their
    mean 4–16 deg."""
    predicted = set(joints)
    prefix = "s/"
    return {
        name[len(prefix) :]: float(value["mean"])
        for name, value in statistics.items()
        if name.startswith(prefix) and name[len(prefix) :] not in predicted
    }
