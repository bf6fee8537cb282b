"""The live messages (docs/runtime.md, "Live"): one IMU frame in, one prediction out, each a
UTF-8 JSON object with a layout version, so any language can publish and read them.

IMU frame (published by the sensors' side on the input key, e.g. ``pinkp/imu``)::

    {"version": 1, "kind": "pinkp.imu_frame",
     "seq": 17,                 # frame counter of the publisher, +1 per frame
     "t": 0.2833,               # the frame's sample time, seconds (the stream's gap rules use it)
     "sent": 1766534400.123,    # wall clock (time.time()) when published, for latency
     "sensors": {"Pelvis": {"orientation": [9 numbers, R_{I'S} row-major],
                            "specific_force": [3 numbers, m/s², sensor frame, gravity included],
                            "gyro": [3 numbers, rad/s, sensor frame]},   # gyro optional
                 ...}}                                                    # one entry per IMU link

The signals are a sensor's own (its reference frame ``I'``, its case frame ``S``); the live loop
applies the calibration (:mod:`pinkp.runtime.calibration`) as ``run`` does. Prediction
(published by ``python -m pinkp.runtime live`` on the output key, e.g. ``pinkp/prediction``)::

    {"version": 1, "kind": "pinkp.prediction",
     "seq": 17, "t": 0.2833, "sent": ...,   # echoed from the frame it answers
     "horizons": [1, 30, 60],               # steps ahead of the rows below
     "joints": ["jT9T8_rotx", ...],
     "s": [[...], ...], "sdot": [[...], ...],   # (len(horizons), n), rad and rad/s
     "status": {"kind": "solved", "reason": "", "notes": []},
     "bridged": 0,                          # missing frames bridged before this one
     "ood": 0.0, "latency_s": 0.0004}

JSON rather than a binary layout: a frame is a few hundred bytes at 60 Hz, and a reader needs
nothing but a JSON parser. Decoding checks the layout and raises
:class:`~pinkp.errors.InputError` naming the field, so a malformed message is reported, never
half-used.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pinkp.errors import InputError
from pinkp.runtime.refine import RefineKind, RefineStatus
from pinkp.runtime.validate import real_array, rotations

#: The layout version of both messages.
VERSION = 1
FRAME_KIND = "pinkp.imu_frame"
PREDICTION_KIND = "pinkp.prediction"


@dataclass(frozen=True, eq=False)
class ImuFrame:
    """One frame of the IMUs on ``links``: ``orientation (N, 3, 3)`` ``R_{I'S}``,
    ``specific_force (N, 3)`` and optionally ``gyro (N, 3)``, in each sensor's own frames."""

    seq: int
    t: float
    sent: float
    links: tuple[str, ...]
    orientation: np.ndarray
    specific_force: np.ndarray
    gyro: np.ndarray | None = None

    def encode(self) -> bytes:
        sensors = {}
        for k, link in enumerate(self.links):
            entry = {
                "orientation": self.orientation[k].ravel().tolist(),
                "specific_force": self.specific_force[k].tolist(),
            }
            if self.gyro is not None:
                entry["gyro"] = self.gyro[k].tolist()
            sensors[link] = entry
        message = {
            "version": VERSION, "kind": FRAME_KIND, "seq": int(self.seq), "t": float(self.t),
            "sent": float(self.sent), "sensors": sensors,
        }  # fmt: skip
        return json.dumps(message).encode()

    @classmethod
    def decode(cls, payload: bytes, links: Sequence[str]) -> ImuFrame:
        """The frame in ``payload``, its sensors in the order of ``links`` (all required)."""
        message = _message(payload, FRAME_KIND)
        sensors = message.get("sensors")
        if not isinstance(sensors, dict):
            raise InputError("an IMU frame needs a 'sensors' object")
        missing = [link for link in links if link not in sensors]
        if missing:
            raise InputError(f"the IMU frame lacks the sensors {missing}")
        entries = [sensors[link] for link in links]
        n = len(links)
        if not all(isinstance(e, dict) for e in entries):
            raise InputError("each sensor of an IMU frame must be an object")
        try:
            ori = [e["orientation"] for e in entries]
            force = [e["specific_force"] for e in entries]
        except KeyError as e:
            raise InputError(f"an IMU frame's sensor lacks {e}") from None
        has_gyro = [("gyro" in e) for e in entries]
        if any(has_gyro) and not all(has_gyro):
            raise InputError("an IMU frame must give the gyro of every sensor or of none")
        gyro = real_array("gyro", [e["gyro"] for e in entries], (n, 3)) if all(has_gyro) else None
        orientation = real_array("orientation", ori, (n, 9)).reshape(n, 3, 3)
        return cls(
            seq=_number(message, "seq", int),
            t=_number(message, "t", float),
            sent=_number(message, "sent", float),
            links=tuple(links),
            orientation=rotations("orientation", orientation, (n,)),
            specific_force=real_array("specific_force", force, (n, 3)),
            gyro=gyro,
        )


@dataclass(frozen=True, eq=False)
class PredictionMessage:
    """The answer to one :class:`ImuFrame`: ``s``, ``sdot`` ``(H, n)`` at ``horizons``."""

    seq: int
    t: float
    sent: float
    horizons: tuple[int, ...]
    joints: tuple[str, ...]
    s: np.ndarray
    sdot: np.ndarray
    status: RefineStatus
    bridged: int
    ood: float
    latency_s: float

    def encode(self) -> bytes:
        message = {
            "version": VERSION, "kind": PREDICTION_KIND, "seq": int(self.seq),
            "t": float(self.t), "sent": float(self.sent), "horizons": list(self.horizons),
            "joints": list(self.joints), "s": self.s.tolist(), "sdot": self.sdot.tolist(),
            "status": {
                "kind": self.status.kind.value, "reason": self.status.reason,
                "notes": list(self.status.notes),
            },
            "bridged": int(self.bridged), "ood": float(self.ood),
            "latency_s": float(self.latency_s),
        }  # fmt: skip
        return json.dumps(message).encode()

    @classmethod
    def decode(cls, payload: bytes) -> PredictionMessage:
        message = _message(payload, PREDICTION_KIND)
        try:
            horizons = tuple(int(h) for h in message["horizons"])
            joints = tuple(str(j) for j in message["joints"])
            status = message["status"]
            kind = RefineKind(status["kind"])
            notes = tuple(str(x) for x in status.get("notes", ()))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"a malformed prediction message ({e})") from None
        shape = (len(horizons), len(joints))
        return cls(
            seq=_number(message, "seq", int),
            t=_number(message, "t", float),
            sent=_number(message, "sent", float),
            horizons=horizons,
            joints=joints,
            s=real_array("s", message.get("s"), shape),
            sdot=real_array("sdot", message.get("sdot"), shape),
            status=RefineStatus(kind, str(status.get("reason", "")), notes),
            bridged=_number(message, "bridged", int),
            ood=_number(message, "ood", float),
            latency_s=_number(message, "latency_s", float),
        )


def _message(payload: bytes, kind: str) -> dict:
    try:
        message = json.loads(bytes(payload).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"a {kind} message is not UTF-8 JSON ({e})") from None
    if not isinstance(message, dict) or message.get("kind") != kind:
        raise InputError(f"not a {kind} message")
    if message.get("version") != VERSION:
        raise InputError(
            f"a {kind} message of layout version {message.get('version')!r}; this reader "
            f"reads version {VERSION}"
        )
    return message


def _number(message: dict, key: str, kind: type):
    value = message.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"the message's {key!r} must be a number, got {value!r}")
    if kind is int and value != int(value):
        raise InputError(f"the message's {key!r} must be an integer, got {value!r}")
    return kind(value)
