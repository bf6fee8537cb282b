"""Live: IMU frames from a zenoh key through a :class:`~pinkp.runtime.run.CalibratedStream`,
each prediction published on another key (``python -m pinkp.runtime live``), and the sensors'
side for trying it without sensors (``python -m pinkp.runtime publish``: a recording replayed in
real time). The messages are :mod:`pinkp.runtime.messages`.

zenoh (eclipse-zenoh) is the transport of the paper's own implementation: peer to peer without a
broker, or through a router across networks. Sessions are peers; ``listen`` / ``connect``
endpoints (``tcp/127.0.0.1:7447``) pin who talks to whom, and without them zenoh's own scouting
finds peers on the local network.

Late and missing frames follow the stream's own gap rules (:meth:`pinkp.runtime.Stream.step`):
a frame whose ``t`` skips frame periods is bridged with the stream's predictions (the prediction
says how many in ``bridged``), one that arrives out of order or repeated is dropped and
reported, and a gap longer than the stream can bridge resets the stream to its rest state
(reported too). Ctrl-C stops the loop cleanly: the sessions are closed and the summary printed.
"""

from __future__ import annotations

import json
import queue
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from pinkp.errors import InputError, StreamGapError
from pinkp.runtime.messages import ImuFrame, PredictionMessage
from pinkp.runtime.run import DEFAULT_HORIZONS, CalibratedStream, horizons_of

DEFAULT_INPUT_KEY = "pinkp/imu"
DEFAULT_OUTPUT_KEY = "pinkp/prediction"


def _zenoh():
    try:
        import zenoh
    except ImportError:
        raise InputError(
            "live streams need eclipse-zenoh: pip install 'pinkp[live]' (or eclipse-zenoh)"
        ) from None
    return zenoh


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), scout: bool = True):
    """A zenoh peer session listening on / connecting to the given endpoints; ``scout=False``
    turns off multicast scouting (peers are then only those named)."""
    zenoh = _zenoh()
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if not scout:
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("scouting/gossip/enabled", "false")
    try:
        return zenoh.open(config)
    except Exception as e:  # zenoh raises its own ZError for bad endpoints
        raise InputError(
            f"cannot open a zenoh session (listen {list(listen)}, connect {list(connect)}): {e}"
        ) from None


@dataclass
class LiveReport:
    """What a live run saw: frames received and answered, and the ones it could not use."""

    received: int = 0
    published: int = 0
    bridged: int = 0
    resets: int = 0
    dropped: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "received": self.received, "published": self.published, "bridged": self.bridged,
            "resets": self.resets, "dropped": len(self.dropped),
        }  # fmt: skip


class LiveLoop:
    """Subscribes to ``input_key`` on ``session`` and answers each IMU frame with a
    :class:`PredictionMessage` on ``output_key``. ``on_prediction(frame, prediction)`` (e.g. a
    3-D view) is called after each publication; ``log`` gets one line per dropped frame or
    reset."""

    def __init__(
        self,
        stream: CalibratedStream,
        session,
        input_key: str = DEFAULT_INPUT_KEY,
        output_key: str = DEFAULT_OUTPUT_KEY,
        horizons: Sequence[int] | str = DEFAULT_HORIZONS,
        on_prediction: Callable | None = None,
        log: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
    ):
        self.stream, self.session = stream, session
        self.horizons = horizons_of(stream.stream, horizons)
        self._index = np.array(self.horizons) - 1
        self.report = LiveReport()
        self._on_prediction, self._log = on_prediction, log
        self._frames: queue.Queue = queue.Queue()
        # zenoh calls back from its own threads: the frames queue up for this one, where the
        # stream runs (so Ctrl-C reaches the loop, and steps never overlap).
        self._subscriber = session.declare_subscriber(
            input_key, lambda sample: self._frames.put(sample.payload.to_bytes())
        )
        self._publisher = session.declare_publisher(output_key)

    def run(self, max_frames: int | None = None, idle_timeout: float | None = None) -> LiveReport:
        """Answers frames until ``max_frames`` were received, no frame came for
        ``idle_timeout`` seconds, or Ctrl-C; returns the report."""
        try:
            while max_frames is None or self.report.received < max_frames:
                try:
                    payload = self._frames.get(timeout=idle_timeout if idle_timeout else 0.2)
                except queue.Empty:
                    if idle_timeout:
                        break
                    continue
                self.report.received += 1
                self.handle(payload)
        except KeyboardInterrupt:
            pass
        finally:
            self._subscriber.undeclare()
            self._publisher.undeclare()
        return self.report

    def handle(self, payload: bytes) -> PredictionMessage | None:
        """One received message: the published answer, or None when the frame was dropped."""
        links = self.stream.calibration.links
        try:
            frame = ImuFrame.decode(payload, links)
        except InputError as e:
            self._drop(f"a malformed frame dropped: {e}")
            return None
        try:
            pred = self.stream.step(frame.orientation, frame.specific_force, frame.gyro, t=frame.t)
        except StreamGapError as e:  # a gap longer than the stream bridges: start again
            self.stream.stream.reset()
            self.report.resets += 1
            self._log(f"frame {frame.seq} (t = {frame.t:.3f} s): {e}; the stream restarts")
            pred = self.stream.step(frame.orientation, frame.specific_force, frame.gyro, t=frame.t)
        except InputError as e:  # late, repeated or out of order
            self._drop(f"frame {frame.seq} (t = {frame.t:.3f} s) dropped: {e}")
            return None
        self.report.bridged += pred.bridged
        if pred.bridged:
            self._log(f"frame {frame.seq}: {pred.bridged} missing frame(s) bridged")
        message = PredictionMessage(
            seq=frame.seq, t=frame.t, sent=frame.sent, horizons=self.horizons,
            joints=self.stream.stream.joint_names, s=pred.s[self._index],
            sdot=pred.sdot[self._index], status=pred.status, bridged=pred.bridged,
            ood=pred.ood, latency_s=pred.latency_s,
        )  # fmt: skip
        self._publisher.put(message.encode())
        self.report.published += 1
        if self._on_prediction is not None:
            self._on_prediction(frame, pred)
        return message

    def _drop(self, line: str) -> None:
        self.report.dropped.append(line)
        self._log(line)


def publish_frames(
    session,
    frames: Iterable[ImuFrame],
    key: str = DEFAULT_INPUT_KEY,
    speed: float = 1.0,
    drop: Iterable[int] = (),
) -> int:
    """Publishes ``frames`` on ``key`` at their own pace (``t`` divided by ``speed``; 0: as
    fast as possible), each stamped with the wall clock when sent; the ``seq`` in ``drop`` are
    left out (a lost frame, for tests). Returns the number published."""
    publisher = session.declare_publisher(key)
    skipped, count, start, first = set(drop), 0, time.perf_counter(), None
    try:
        for frame in frames:
            first = frame.t if first is None else first
            if speed > 0:
                delay = start + (frame.t - first) / speed - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            if frame.seq in skipped:
                continue
            stamped = ImuFrame(
                seq=frame.seq, t=frame.t, sent=time.time(), links=frame.links,
                orientation=frame.orientation, specific_force=frame.specific_force,
                gyro=frame.gyro,
            )  # fmt: skip
            publisher.put(stamped.encode())
            count += 1
    finally:
        publisher.undeclare()
    return count


def recording_frames(recording) -> Iterable[ImuFrame]:
    """The frames of a :class:`pinkp.imu.ImuRecording` as the sensors would send them."""
    for k in range(len(recording.t)):
        yield ImuFrame(
            seq=k, t=float(recording.t[k]), sent=0.0, links=tuple(recording.links),
            orientation=recording.orientation[k], specific_force=recording.specific_force[k],
            gyro=None if recording.gyro is None else recording.gyro[k],
        )  # fmt: skip


__all__ = [
    "DEFAULT_INPUT_KEY",
    "DEFAULT_OUTPUT_KEY",
    "LiveLoop",
    "LiveReport",
    "open_session",
    "publish_frames",
    "recording_frames",
]
