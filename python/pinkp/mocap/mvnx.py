"""Reader for Xsens MVNX motion-capture files (the XML export of Xsens MVN), for the importer.

MVNX conventions (Xsens; docs/data.md): the "global" frame is z up, x forward
at the start, right-handed; quaternions are ``w x y z`` and rotate segment / sensor coordinates
into the global frame; segment ``velocity`` and ``angularVelocity`` and ``sensorFreeAcceleration``
(gravity removed) are expressed in the global frame; positions are metres.

The two layouts in circulation differ as follows; the reader tells them apart by the elements it
finds, not by the version string, so either works whatever the ``version`` attribute says:

- version 3 (MVN 4.x): segment points hold ``<pos_s>``; the calibration frames are ``npose`` and
  ``tpose`` with negative ``index``; the sensor signals are ``sensorAcceleration`` (specific
  force, gravity included, in the sensor frame) and ``sensorAngularVelocity`` (sensor frame).
- version 4 (MVN 2018+): points hold ``<pos_b>``; the calibration frames are ``identity``,
  ``tpose`` and ``tpose-isb`` without ``index``; the sensor signals are
  ``sensorFreeAcceleration`` and ``sensorOrientation`` (plus ``footContacts``,
  ``jointAngleErgo``, which this reader skips, as it does joint angles, magnetic field, angular
  accelerations and the centre of mass).

Both keep ``<segments>``, ``<sensors>``, ``<joints>`` and ``<frames>`` under ``<subject>``, in
the Xsens namespace ``http://www.xsens.com/mvn/mvnx`` (files without a namespace are read too).

The file is streamed with :func:`xml.etree.ElementTree.iterparse`: every ``<frame>`` is parsed
into arrays and dropped at once, so memory is that of the arrays, not of the XML tree. Document
type declarations are refused before parsing (so entity expansion cannot blow up), and every
defect raises :class:`~pinkp.errors.RecordingError` naming the file and, where it applies, the
frame and element.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from pinkp.errors import RecordingError, UnknownNameError

MVNX_NAMESPACE = "http://www.xsens.com/mvn/mvnx"

#: The calibration frame preferred for :meth:`Mvnx.estimated_height`, most upright first.
HEIGHT_REFERENCE_FRAMES: tuple[str, ...] = ("identity", "npose", "tpose")

#: Per frame element read: (the :class:`Mvnx` field, per "segment" or "sensor", numbers per item).
_SIGNALS: dict[str, tuple[str, str, int]] = {
    "orientation": ("segment_orientation", "segment", 4),
    "position": ("segment_position", "segment", 3),
    "velocity": ("segment_velocity", "segment", 3),
    "angularVelocity": ("segment_angular_velocity", "segment", 3),
    "acceleration": ("segment_acceleration", "segment", 3),
    "sensorFreeAcceleration": ("sensor_free_acceleration", "sensor", 3),
    "sensorOrientation": ("sensor_orientation", "sensor", 4),
    "sensorAngularVelocity": ("sensor_angular_velocity", "sensor", 3),
    "sensorAcceleration": ("sensor_acceleration", "sensor", 3),
}
#: Elements every frame (normal or calibration) must have; calibration frames keep only these.
_POSE = ("orientation", "position")
_POINT_TAGS = ("pos_b", "pos_s")
#: How far a stored quaternion's norm may stray from 1 (the files round to 6 decimals).
_QUATERNION_NORM_TOLERANCE = 1e-3
#: The longest prolog (XML declaration and comments before the root element) looked at.
_PROLOG_LIMIT = 1 << 20


@dataclass(frozen=True, eq=False)
class Mvnx:
    """One MVNX recording: the subject's segment model and the recorded frames.

    Arrays have the frames (type ``normal``) first, then segments ``S`` or sensors ``N`` in
    file order. Rotation matrices map segment / sensor coordinates to the global frame.
    """

    source: str
    version: str
    frame_rate: float
    segments: tuple[str, ...]
    segment_points: dict[str, dict[str, np.ndarray]]
    sensors: tuple[str, ...]
    joints: tuple[tuple[str, str, str], ...]
    time: np.ndarray
    segment_orientation: np.ndarray
    segment_position: np.ndarray
    segment_velocity: np.ndarray | None
    segment_angular_velocity: np.ndarray | None
    segment_acceleration: np.ndarray | None
    sensor_free_acceleration: np.ndarray | None
    sensor_orientation: np.ndarray | None
    #: Gyroscope, rad/s in the sensor frame (version 3 ``sensorAngularVelocity``).
    sensor_angular_velocity: np.ndarray | None
    #: Per calibration frame type (``identity``, ``tpose``, ``npose``, ...): ``orientation``
    #: (S, 3, 3) and ``position`` (S, 3).
    calibration: dict[str, dict[str, np.ndarray]]
    #: Accelerometer (specific force, gravity included), m/s² in the sensor frame (version 3
    #: ``sensorAcceleration``); ``R_S @ a`` is about ``(0, 0, +9.8)`` at rest.
    sensor_acceleration: np.ndarray | None = None

    @property
    def frames(self) -> int:
        """The number of recorded (``normal``) frames."""
        return len(self.time)

    def segment_index(self, label: str) -> int:
        """The position of segment ``label`` along the segment axis of the arrays."""
        return _index(self.segments, label, "segment", self.source)

    def sensor_index(self, label: str) -> int:
        """The position of sensor ``label`` along the sensor axis of the arrays."""
        return _index(self.sensors, label, "sensor", self.source)

    def missing_sensors(self, required: Sequence[str]) -> list[str]:
        """The labels of ``required`` this recording has no sensor for, in ``required``'s
        order (an importer needs the model's IMUs, e.g. :data:`pinkp.body.IMU_LINKS`)."""
        return [label for label in required if label not in self.sensors]

    def estimated_height(self) -> float:
        """The subject's standing height in metres.

        Recipe: take the first calibration frame of :data:`HEIGHT_REFERENCE_FRAMES` the file has
        (an upright pose; otherwise the first recorded frame), place every segment point (and
        segment origin) in the global frame with that frame's segment poses, and return the
        highest point's z (the top of the head) minus the lowest (a foot-sole point).
        """
        reference = next((k for k in HEIGHT_REFERENCE_FRAMES if k in self.calibration), None)
        if reference is None:
            orientation, position = self.segment_orientation[0], self.segment_position[0]
        else:
            orientation = self.calibration[reference]["orientation"]
            position = self.calibration[reference]["position"]
        heights = [position[:, 2]]
        for s, label in enumerate(self.segments):
            points = self.segment_points[label]
            if points:
                local = np.stack(list(points.values()))
                heights.append(position[s, 2] + local @ orientation[s, 2])
        z = np.concatenate(heights)
        return float(z.max() - z.min())


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)`` stored ``w x y z``
    (Xsens order). The quaternions are normalised first: the files round them to 6 decimals."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(row, -1) for row in rows], -2)


def read_mvnx(path: str | Path) -> Mvnx:
    """Read an MVNX file (version 3 or 4 layout; see the module docstring).

    Raises :class:`~pinkp.errors.RecordingError` when the file cannot be read, is not
    well-formed XML, has a document type declaration, is not MVNX, lacks the subject's frame
    rate, segments or recorded frames, or when a frame's number list is not numeric, not
    finite, or not as long as the segment / sensor counts require.
    """
    source = str(path)
    try:
        with open(path, "rb") as stream:
            _refuse_doctype(stream, source)
            stream.seek(0)
            return _Reader(source).read(stream)
    except OSError as exc:
        raise RecordingError(
            f"{source}: cannot read the MVNX file ({exc.strerror or exc})"
        ) from exc


def _index(labels: tuple[str, ...], label: str, kind: str, source: str) -> int:
    try:
        return labels.index(label)
    except ValueError:
        raise UnknownNameError(
            f"{source} has no {kind} {label!r}; its {kind}s are {', '.join(labels) or 'none'}"
        ) from None


def _refuse_doctype(stream: IO[bytes], source: str) -> None:
    """Raise if the prolog (before the root element) holds a ``<!DOCTYPE`` or any other ``<!``
    declaration. XML allows entity declarations only there, so once the prolog is clean no
    entity can be defined, let alone expanded. Comments are skipped: Xsens writes a commented-out
    ``<!DOCTYPE`` into every file."""
    head = stream.read(_PROLOG_LIMIT)
    if head.startswith((b"\xff\xfe", b"\xfe\xff")) or b"\x00" in head[:4]:
        raise RecordingError(f"{source}: not UTF-8 (MVNX files are UTF-8 XML)")
    i = 3 if head.startswith(b"\xef\xbb\xbf") else 0
    while True:
        while i < len(head) and head[i] in b" \t\r\n":
            i += 1
        if head.startswith(b"<?", i):
            end, skip = head.find(b"?>", i), 2
        elif head.startswith(b"<!--", i):
            end, skip = head.find(b"-->", i + 4), 3
        elif head.startswith(b"<!", i):
            raise RecordingError(
                f"{source}: document type and entity declarations (<!DOCTYPE, <!ENTITY) are "
                "refused in MVNX files"
            )
        else:
            return  # the root element (or text the XML parser will reject)
        if end < 0:
            if len(head) == _PROLOG_LIMIT:
                raise RecordingError(f"{source}: no root element in the first 1 MiB")
            return  # an unterminated comment: the XML parser reports it
        i = end + skip


def _local(tag: str) -> tuple[str, str]:
    """(namespace, local name) of an ElementTree tag ``{ns}name``."""
    if tag.startswith("{"):
        namespace, _, name = tag[1:].partition("}")
        return namespace, name
    return "", tag


class _Reader:
    """The streaming parse of one file: the subject's header elements as they end, then one
    frame at a time into per-signal lists."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.version: str | None = None
        self.frame_rate: float | None = None
        self.segments: list[str] = []
        self.points: dict[str, dict[str, np.ndarray]] = {}
        self.sensors: list[str] = []
        self.joints: list[tuple[str, str, str]] = []
        self.counts: dict[str, int] | None = None  # set when <frames> starts
        self.signals: dict[str, list[np.ndarray]] | None = None  # set by the first normal frame
        self.indices: list[int] = []
        self.calibration: dict[str, dict[str, np.ndarray]] = {}

    def fail(self, message: str) -> RecordingError:
        return RecordingError(f"{self.source}: {message}")

    def read(self, stream: IO[bytes]) -> Mvnx:
        stack: list[str] = []
        frames: ET.Element | None = None
        try:
            for event, elem in ET.iterparse(stream, events=("start", "end")):
                namespace, name = _local(elem.tag)
                if event == "start":
                    if not stack:
                        self.root(namespace, name, elem)
                    parent = stack[-1] if stack else ""
                    stack.append(name)
                    if (parent, name) == ("mvnx", "subject"):
                        self.subject(elem)
                    elif (parent, name) == ("subject", "frames"):
                        frames = elem
                        self.start_frames(elem)
                    continue
                stack.pop()
                parent = stack[-1] if stack else ""
                if (parent, name) == ("segments", "segment"):
                    self.segment(elem)
                elif (parent, name) == ("sensors", "sensor"):
                    self.sensors.append(self.label(elem, "<sensor>"))
                elif (parent, name) == ("joints", "joint"):
                    self.joint(elem)
                elif (parent, name) == ("frames", "frame") and frames is not None:
                    self.frame(elem)
                    frames.clear()  # drop the frame; <frames>' attributes were read at start
        except ET.ParseError as exc:
            line, column = exc.position
            raise self.fail(f"not well-formed XML at line {line}, column {column} ({exc})") from exc
        return self.result()

    def root(self, namespace: str, name: str, elem: ET.Element) -> None:
        if name != "mvnx" or namespace not in ("", MVNX_NAMESPACE):
            raise self.fail(f"not an MVNX file (the root element is <{elem.tag}>, not <mvnx>)")
        self.version = elem.get("version")
        if not self.version:
            raise self.fail("<mvnx> has no version attribute")

    def subject(self, elem: ET.Element) -> None:
        if self.frame_rate is not None:
            raise self.fail("several <subject> elements (one recorded subject per file is read)")
        rate = elem.get("frameRate")
        self.frame_rate = _float(rate)
        if self.frame_rate is None or not np.isfinite(self.frame_rate) or self.frame_rate <= 0:
            raise self.fail(f"<subject> frameRate {rate!r} is not a positive number")

    def label(self, elem: ET.Element, what: str) -> str:
        label = elem.get("label")
        if not label:
            raise self.fail(f"a {what} has no label")
        return label

    def segment(self, elem: ET.Element) -> None:
        label = self.label(elem, "<segment>")
        if label in self.points:
            raise self.fail(f"segment {label!r} is listed twice")
        points: dict[str, np.ndarray] = {}
        for point in elem.iter():
            if _local(point.tag)[1] != "point":
                continue
            name = self.label(point, f"<point> of segment {label!r}")
            where = f"point {name!r} of segment {label!r}"
            position = [c for c in point if _local(c.tag)[1] in _POINT_TAGS]
            if len(position) != 1 or name in points:
                raise self.fail(f"{where}: expected one <pos_b> or <pos_s> and a unique label")
            points[name] = self.numbers(position[0].text, 3, where)
        self.segments.append(label)
        self.points[label] = points
        elem.clear()

    def joint(self, elem: ET.Element) -> None:
        label = self.label(elem, "<joint>")
        connectors = {_local(c.tag)[1]: (c.text or "").strip() for c in elem}
        first, second = connectors.get("connector1"), connectors.get("connector2")
        if not first or not second:
            raise self.fail(f"joint {label!r} lacks <connector1> or <connector2>")
        self.joints.append((label, first, second))

    def start_frames(self, elem: ET.Element) -> None:
        if not self.segments:
            raise self.fail("no <segments> before <frames>")
        self.counts = {"segment": len(self.segments), "sensor": len(self.sensors)}
        for kind in self.counts:
            stated = elem.get(f"{kind}Count")
            if stated is not None and stated.strip() != str(self.counts[kind]):
                raise self.fail(
                    f"<frames> {kind}Count={stated!r} but <{kind}s> lists {self.counts[kind]}"
                )

    def numbers(self, text: str | None, count: int, where: str) -> np.ndarray:
        """``count`` finite numbers from a whitespace-separated list."""
        tokens = (text or "").split()
        if len(tokens) != count:
            raise self.fail(f"{where}: {len(tokens)} numbers, expected {count}")
        try:
            values = np.array(tokens, dtype=np.float64)
        except ValueError:
            bad = next(t for t in tokens if _float(t) is None)
            raise self.fail(f"{where}: {bad!r} is not a number") from None
        if not np.isfinite(values).all():
            raise self.fail(f"{where}: non-finite value (NaN or infinity)")
        return values

    def frame(self, elem: ET.Element) -> None:
        assert self.counts is not None  # <frames> started before its first <frame> ended
        kind, index = elem.get("type"), elem.get("index")
        if not kind:
            raise self.fail(f"frame {len(self.indices) + len(self.calibration)} has no type")
        normal = kind == "normal"
        name = f"frame {index}" if normal else f"{kind} frame"
        values: dict[str, np.ndarray] = {}
        for child in elem:
            tag = _local(child.tag)[1]
            if tag not in _SIGNALS or not (normal or tag in _POSE):
                continue
            if tag in values:
                raise self.fail(f"{name}: <{tag}> appears twice")
            _, per, width = _SIGNALS[tag]
            count = self.counts[per]
            where = f"{name} <{tag}> ({count} {per}s x {width})"
            values[tag] = self.numbers(child.text, count * width, where).reshape(count, width)
        for tag in _POSE:
            if tag not in values:
                raise self.fail(f"{name} has no <{tag}>")
        if normal:
            self.normal_frame(name, index, values)
        elif kind in self.calibration:
            raise self.fail(f"two calibration frames of type {kind!r}")
        else:
            orientation = self.rotations(values["orientation"][None], "orientation", [name])
            self.calibration[kind] = {"orientation": orientation[0], "position": values["position"]}

    def normal_frame(self, name: str, index: str | None, values: dict[str, np.ndarray]) -> None:
        try:
            number = int(index) if index is not None else None
        except ValueError:
            number = None
        if number is None:
            raise self.fail(f"a normal frame has index {index!r}, not an integer")
        if self.indices and number <= self.indices[-1]:
            raise self.fail(f"{name} follows frame {self.indices[-1]} (indices must increase)")
        if self.signals is None:
            self.signals = {tag: [] for tag in values}
        if values.keys() != self.signals.keys():
            difference = sorted(set(values) ^ set(self.signals))
            raise self.fail(
                f"{name}: <{difference[0]}> is present in some recorded frames and not in others"
            )
        self.indices.append(number)
        for tag, value in values.items():
            self.signals[tag].append(value)

    def rotations(self, q: np.ndarray, tag: str, frame_names: Sequence[str]) -> np.ndarray:
        """Rotation matrices of ``(F, K, 4)`` quaternions, refusing ones far from unit norm."""
        norm = np.linalg.norm(q, axis=-1)
        bad = np.argwhere(np.abs(norm - 1) > _QUATERNION_NORM_TOLERANCE)
        if len(bad):
            f, k = bad[0]
            labels = self.segments if _SIGNALS[tag][1] == "segment" else self.sensors
            raise self.fail(
                f"{frame_names[f]} <{tag}>: the quaternion of {labels[k]!r} has norm "
                f"{norm[f, k]:.6g}, not 1"
            )
        return quaternion_to_matrix(q)

    def result(self) -> Mvnx:
        if self.version is None or self.frame_rate is None:
            raise self.fail("no <mvnx> root with a <subject>")
        if self.counts is None:
            raise self.fail("no <frames> element")
        if self.signals is None:
            raise self.fail("no recorded frames (none of type 'normal')")
        names = [f"frame {i}" for i in self.indices]
        arrays: dict[str, np.ndarray | None] = {field: None for field, _, _ in _SIGNALS.values()}
        for tag, frames in self.signals.items():
            field, _, width = _SIGNALS[tag]
            stacked = np.stack(frames)
            arrays[field] = self.rotations(stacked, tag, names) if width == 4 else stacked
        index = np.asarray(self.indices, dtype=np.float64)
        return Mvnx(
            source=self.source,
            version=self.version,
            frame_rate=self.frame_rate,
            segments=tuple(self.segments),
            segment_points=self.points,
            sensors=tuple(self.sensors),
            joints=tuple(self.joints),
            time=(index - index[0]) / self.frame_rate,
            calibration=self.calibration,
            **arrays,  # type: ignore[arg-type]
        )


def _float(text: str | None) -> float | None:
    """``text`` as a float, or None when it is missing or not a number."""
    try:
        return float(text) if text is not None else None
    except ValueError:
        return None
