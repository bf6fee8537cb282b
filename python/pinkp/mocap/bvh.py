"""BVH motion files: read, write, and the two facts an importer needs that a BVH file does not
state (its length unit and its vertical axis).

The reader is plain numpy and vectorised over frames: the MOTION block becomes one
``(frames, channels)`` array in a single conversion, the Euler rotations of every frame and
joint are built at once, and forward kinematics loops over joints only, each step a batched
product over all frames. Per-joint, per-frame Python objects (as in ``bvhio``, which the tests
use as the independent peer) are too slow for importing a few hundred clips and retargeting
them by IK within a couple of minutes.

Semantics (the standard ones, as in the Biovision format description and ``bvhio``):

- A joint's local transform is ``(R, t)``: ``R`` is the product of its rotation channels in the
  order the CHANNELS line lists them, ``R = R_c1 R_c2 R_c3`` (intrinsic rotations applied to
  column vectors; degrees in the file); ``t`` is its OFFSET with each position channel
  *replacing* the matching component. The global pose is ``R_g = R_g,parent R`` and
  ``p_g = p_g,parent + R_g,parent t``.
- ``End Site`` blocks become joints named ``<parent>_End`` (``_End2``, ... when a joint has
  several) with no channels, so their positions (head top, finger tips, toe tips) are available
  like any other joint's.
- Values stay in the file's units and axes; :func:`units` and :func:`up_axis` detect both, and
  :func:`world_poses` converts to pinkp's world (metres, z up; docs/design.md §2).

Every malformed input raises :class:`pinkp.errors.RecordingError` naming the file and the line.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass, field
from numbers import Real
from pathlib import Path

import numpy as np

from pinkp.errors import InputError, RecordingError, UnknownNameError
from pinkp.rotations import exp_so3

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
"""The six channel names of the format, in their canonical spelling."""

UNITS: tuple[tuple[str, float], ...] = (
    ("m", 1.0),
    ("cm", 0.01),
    ("mm", 0.001),
    ("in", 0.0254),
    ("cmu", 0.0254 / 0.45),
)
"""Candidate file units and their size in metres. ``cmu`` is the CMU ASF length unit (1/0.45
inch) kept by the common CMU BVH conversions."""

HEIGHT_RANGE_M = (1.2, 2.1)
"""Plausible standing heights (m) used to detect the unit. The candidate units differ by
factors of at least 2.25 > 2.1 / 1.2, so at most one unit puts a height into this range."""

_HEAD_WORDS = ("head", "neck")  # in order of preference
_FOOT_WORDS = ("foot", "toe", "ankle")
_AXES = "XYZ"


@dataclass(frozen=True, eq=False)
class Bvh:
    """A BVH file's skeleton and motion, in file order, file units and file axes.

    Joints are in the file's depth-first order (a parent always precedes its children), which is
    also the order of their channels in each MOTION row.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    is_end: np.ndarray
    frame_time: float
    motion: np.ndarray
    source: str | None = None
    _rot: tuple[np.ndarray, ...] = field(init=False, repr=False)
    _pos: tuple[np.ndarray, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Validate the arrays (a hand-built ``Bvh`` must be writable and readable back) and
        precompute the index arrays that vectorise the channel lookups."""
        where = self.source or "<bvh>"
        names, channels = tuple(self.names), tuple(tuple(c) for c in self.channels)
        j = len(names)
        try:
            parents = np.asarray(self.parents)
            offsets = np.asarray(self.offsets, dtype=np.float64)
            is_end = np.asarray(self.is_end, dtype=bool)
            motion = np.asarray(self.motion, dtype=np.float64)
            frame_time = float(self.frame_time)
        except (TypeError, ValueError) as err:
            raise InputError(f"{where}: non-numeric skeleton or motion data ({err})") from None
        if parents.shape != (j,) or not np.issubdtype(parents.dtype, np.integer):
            raise InputError(f"{where}: parents must be {j} integers, got shape {parents.shape}")
        if offsets.shape != (j, 3) or is_end.shape != (j,) or len(channels) != j:
            raise InputError(
                f"{where}: offsets {offsets.shape}, is_end {is_end.shape} and channels "
                f"({len(channels)}) must match the {j} names"
            )
        if len(set(names)) != j or any(not n or n.split() != [n] for n in names):
            raise InputError(f"{where}: joint names must be unique, non-empty, without spaces")
        count = sum(len(c) for c in channels)
        if motion.ndim != 2 or motion.shape[1] != count:
            raise InputError(f"{where}: motion must be (frames, {count}), got {motion.shape}")
        if not (np.isfinite(offsets).all() and np.isfinite(motion).all()):
            raise InputError(f"{where}: offsets and motion must be finite")
        if not (np.isfinite(frame_time) and frame_time > 0):
            raise InputError(f"{where}: frame_time must be positive, got {frame_time}")
        _check_tree(where, names, parents, channels, is_end)
        parents = parents.astype(np.intp)
        for name, value in (("names", names), ("channels", channels), ("parents", parents)):
            object.__setattr__(self, name, value)
        for name, value in (("offsets", offsets), ("is_end", is_end), ("motion", motion)):
            object.__setattr__(self, name, value)
        for array in (self.parents, self.offsets, self.is_end, self.motion):
            array.flags.writeable = False
        object.__setattr__(self, "frame_time", frame_time)
        rot, pos = _channel_layout(channels)
        object.__setattr__(self, "_rot", rot)
        object.__setattr__(self, "_pos", pos)

    def __repr__(self) -> str:
        return (
            f"Bvh({self.source or '<bvh>'}: {self.joint_count} joints, {self.frames} frames "
            f"at {self.fps:.6g} fps)"
        )

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def frames(self) -> int:
        return self.motion.shape[0]

    @property
    def joint_count(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """The position of joint ``name`` in :attr:`names`."""
        try:
            return self.names.index(name)
        except ValueError:
            raise UnknownNameError(
                f"{self.source or '<bvh>'}: no joint named {name!r} (joints: "
                f"{', '.join(self.names)})"
            ) from None

    def local_rotations(self) -> np.ndarray:
        """``(F, J, 3, 3)``: each joint's rotation channels multiplied in their listed order
        (intrinsic, ``R = R_c1 R_c2 R_c3``); identity where a joint has no rotation channel."""
        cols, joints, slots, axes = self._rot
        vectors = np.zeros((self.frames, self.joint_count, slots.max(initial=0) + 1, 3))
        vectors[:, joints, slots, axes] = np.deg2rad(self.motion[:, cols])
        elementary = exp_so3(vectors)  # (F, J, slots, 3, 3); identity where a slot is unused
        rotations = elementary[:, :, 0]
        for slot in range(1, elementary.shape[2]):
            rotations = rotations @ elementary[:, :, slot]
        return rotations

    def local_translations(self) -> np.ndarray:
        """``(F, J, 3)``: OFFSET, with each position channel replacing its component."""
        cols, joints, axes = self._pos
        translations = np.broadcast_to(self.offsets, (self.frames, self.joint_count, 3)).copy()
        translations[:, joints, axes] = self.motion[:, cols]
        return translations

    def global_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(F, J, 3)`` and rotations ``(F, J, 3, 3)`` of every joint frame, in file
        units and file axes."""
        local_r, local_t = self.local_rotations(), self.local_translations()
        positions, rotations = np.empty_like(local_t), np.empty_like(local_r)
        for j, parent in enumerate(self.parents):
            if parent < 0:
                positions[:, j], rotations[:, j] = local_t[:, j], local_r[:, j]
            else:
                parent_r = rotations[:, parent]
                rotations[:, j] = parent_r @ local_r[:, j]
                positions[:, j] = positions[:, parent] + (parent_r @ local_t[:, j, :, None])[..., 0]
        return positions, rotations

    def rest_positions(self) -> np.ndarray:
        """``(J, 3)``: the skeleton of the HIERARCHY alone (identity rotations, translations =
        OFFSET, position channels ignored)."""
        positions = np.empty_like(self.offsets)
        for j, parent in enumerate(self.parents):
            positions[j] = self.offsets[j] + (positions[parent] if parent >= 0 else 0.0)
        return positions


def _check_tree(
    where: str,
    names: tuple[str, ...],
    parents: np.ndarray,
    channels: tuple[tuple[str, ...], ...],
    is_end: np.ndarray,
) -> None:
    """Joints must be in depth-first order (what the file layout implies), End Sites leaves
    without channels, and channel lists valid."""
    path: list[int] = []  # the ancestors of the previous joint, and itself
    for j, parent in enumerate(int(p) for p in parents):
        while path and path[-1] != parent:
            path.pop()
        if parent >= 0 and not path:
            raise InputError(
                f"{where}: joint {names[j]!r} has parent {parent}, which is not an ancestor "
                "of the joint before it (joints must be in depth-first file order)"
            )
        if parent >= 0 and is_end[parent]:
            raise InputError(f"{where}: End Site {names[parent]!r} cannot have children")
        if is_end[j] and (channels[j] or parent < 0):
            raise InputError(f"{where}: End Site {names[j]!r} needs a parent and no channels")
        bad = [c for c in channels[j] if c not in CHANNEL_NAMES]
        if bad or len(set(channels[j])) != len(channels[j]):
            raise InputError(f"{where}: joint {names[j]!r} has invalid channels {channels[j]}")
        path.append(j)


def _channel_layout(
    channels: tuple[tuple[str, ...], ...],
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Index arrays mapping motion columns to (joint, rotation slot, axis) and (joint, axis)."""
    rot: list[tuple[int, int, int, int]] = []
    pos: list[tuple[int, int, int]] = []
    column = 0
    for j, names in enumerate(channels):
        slot = 0
        for name in names:
            axis = _AXES.index(name[0])
            if name.endswith("rotation"):
                rot.append((column, j, slot, axis))
                slot += 1
            else:
                pos.append((column, j, axis))
            column += 1

    def arrays(rows: list, width: int) -> tuple[np.ndarray, ...]:
        table = np.array(rows, dtype=np.intp).reshape(-1, width)
        return tuple(table[:, k] for k in range(width))

    return arrays(rot, 4), arrays(pos, 3)


# --------------------------------------------------------------------------------------------
# Reading


_TOKEN = re.compile(r"[{}]|[^\s{}]+")  # braces are tokens even when glued to a word: "}}"


class _Tokens:
    """The HIERARCHY as a stream of (token, line number), with errors that name the line."""

    def __init__(self, where: str, lines: list[str]):
        self.where = where
        self.items = [(tok, n) for n, line in enumerate(lines, 1) for tok in _TOKEN.findall(line)]
        self.i = 0
        self.end_line = len(lines)

    def error(self, message: str, line: int | None = None) -> RecordingError:
        return RecordingError(f"{self.where}, line {line or self.line}: {message}")

    @property
    def line(self) -> int:
        return self.items[self.i][1] if self.i < len(self.items) else self.end_line

    def on_line(self, line: int) -> bool:
        """Whether the next token is on ``line``."""
        return self.i < len(self.items) and self.items[self.i][1] == line

    def peek(self) -> str | None:
        return self.items[self.i][0] if self.i < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.i >= len(self.items):
            raise self.error(f"expected {what} but the HIERARCHY ends (no MOTION after it?)")
        self.i += 1
        return self.items[self.i - 1]

    def expect(self, word: str) -> int:
        token, line = self.next(repr(word))
        if token != word:
            raise self.error(f"expected {word!r}, found {token!r}", line)
        return line

    def offset(self) -> np.ndarray:
        line = self.expect("OFFSET")
        values = [self.next("3 OFFSET values")[0] for _ in range(3)]
        try:
            out = np.array([float(v) for v in values])
        except ValueError:
            raise self.error(f"OFFSET needs 3 numbers, found {values}", line) from None
        if not np.isfinite(out).all():
            raise self.error(f"OFFSET values must be finite, found {values}", line)
        return out

    def channels(self) -> tuple[str, ...]:
        """An optional CHANNELS line: the count, then that many names on the same line."""
        if self.peek() != "CHANNELS":
            return ()
        line = self.expect("CHANNELS")
        count, _ = self.next("the channel count")
        if not count.isdigit():
            raise self.error(f"the channel count must be a whole number, not {count!r}", line)
        canonical = {c.lower(): c for c in CHANNEL_NAMES}
        names = []
        while len(names) < int(count) and self.on_line(line):
            names.append(self.next("a channel name")[0])
        listed = len(names)
        while self.on_line(line) and (self.peek() or "").lower() in canonical:
            self.next("a channel name")
            listed += 1
        if listed != int(count):
            raise self.error(f"CHANNELS declares {count} channels but lists {listed}", line)
        if any(n.lower() not in canonical for n in names):
            raise self.error(f"unknown channel in {names}; known: {', '.join(CHANNEL_NAMES)}", line)
        out = tuple(canonical[n.lower()] for n in names)
        if len(set(out)) != len(out):
            raise self.error(f"a channel appears twice in {names}", line)
        return out


def _parse_hierarchy(
    where: str, lines: list[str]
) -> tuple[list[str], list[int], list[np.ndarray], list[tuple[str, ...]], list[bool]]:
    """Names, parents, offsets, channels and End Site flags, in file order. Iterative (an
    explicit stack), so deeply nested files cannot overflow the Python stack."""
    tokens = _Tokens(where, lines)
    tokens.expect("HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    is_end: list[bool] = []
    open_joints: list[tuple[int, int]] = []  # (joint, line of its "{")
    lines_of: dict[str, int] = {}
    while (token := tokens.peek()) is not None:
        line = tokens.line
        if token in ("ROOT", "JOINT"):
            tokens.next(token)
            if (token == "ROOT") != (not open_joints):
                raise tokens.error(
                    "ROOT inside a joint (missing '}'?)" if open_joints else "JOINT outside ROOT",
                    line,
                )
            name, _ = tokens.next("a joint name")
            if name in lines_of:
                raise tokens.error(f"joint {name!r} already defined at line {lines_of[name]}", line)
            lines_of[name] = line
            brace = tokens.expect("{")
            names.append(name)
            parents.append(open_joints[-1][0] if open_joints else -1)
            offsets.append(tokens.offset())
            channels.append(tokens.channels())
            is_end.append(False)
            open_joints.append((len(names) - 1, brace))
        elif token == "End":
            tokens.next(token)
            if not open_joints:
                raise tokens.error("End Site outside a joint", line)
            tokens.expect("Site")
            tokens.expect("{")
            names.append("")  # named after the hierarchy is complete, see _end_site_names
            parents.append(open_joints[-1][0])
            offsets.append(tokens.offset())
            channels.append(())
            is_end.append(True)
            tokens.expect("}")
        elif token == "}":
            tokens.next(token)
            if not open_joints:
                raise tokens.error("'}' without a matching '{'", line)
            open_joints.pop()
        else:
            expected = "JOINT, End Site or '}'" if open_joints else "ROOT"
            raise tokens.error(f"expected {expected}, found {token!r}", line)
    if open_joints:
        joint, brace = open_joints[-1]
        raise tokens.error(f"missing '}}' for joint {names[joint]!r} opened at line {brace}")
    if not names:
        raise tokens.error("the HIERARCHY has no ROOT")
    _end_site_names(names, parents, is_end)
    return names, parents, offsets, channels, is_end


def _end_site_names(names: list[str], parents: list[int], is_end: list[bool]) -> None:
    """Name End Sites ``<parent>_End``, then ``_End2``, ``_End3``, ... avoiding every name taken."""
    taken = set(names)
    for j in range(len(names)):
        if is_end[j]:
            base, k = f"{names[parents[j]]}_End", 1
            while (name := base if k == 1 else f"{base}{k}") in taken:
                k += 1
            names[j] = name
            taken.add(name)


_FRAMES = re.compile(r"Frames:\s*(\S+)\s*$")
_FRAME_TIME = re.compile(r"Frame\s+Time:\s*(\S+)\s*$")


def _header_value(where: str, lines: list[str], start: int, pattern: re.Pattern, what: str):
    """The value of the first non-blank line at or after ``start`` (0-based), which must match
    ``pattern``; returns (text, index of that line)."""
    k = start
    while k < len(lines) and not lines[k].strip():
        k += 1
    match = pattern.match(lines[k].strip()) if k < len(lines) else None
    if match is None:
        found = repr(lines[k].strip()) if k < len(lines) else "the end of the file"
        raise RecordingError(f"{where}, line {k + 1}: expected '{what} <value>', found {found}")
    return match.group(1), k


def _parse_motion(
    where: str, lines: list[str], start: int, channel_count: int
) -> tuple[float, np.ndarray]:
    """Frame time and the ``(F, C)`` values of the MOTION block whose header starts at line
    index ``start``. Values may wrap over lines; when there is exactly one non-blank line per
    frame, each line must hold exactly one frame."""
    text, k = _header_value(where, lines, start, _FRAMES, "Frames:")
    if not text.isdigit():
        raise RecordingError(f"{where}, line {k + 1}: Frames must be a whole number, not {text!r}")
    frames = int(text)
    text, k = _header_value(where, lines, k + 1, _FRAME_TIME, "Frame Time:")
    try:
        frame_time = float(text)
    except ValueError:
        frame_time = float("nan")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise RecordingError(f"{where}, line {k + 1}: Frame Time must be positive, not {text!r}")
    first = k + 1  # index of the first data line
    rows = [line.split() for line in lines[first:]]
    counts = np.fromiter(map(len, rows), dtype=np.intp, count=len(rows))
    filled = np.flatnonzero(counts)

    def line_of(value_index: int) -> int:
        return first + 1 + int(np.searchsorted(np.cumsum(counts), value_index, side="right"))

    if filled.size == frames and channel_count and (counts[filled] != channel_count).any():
        bad = filled[np.argmax(counts[filled] != channel_count)]
        raise RecordingError(
            f"{where}, line {first + 1 + bad}: {counts[bad]} values, but the HIERARCHY declares "
            f"{channel_count} channels"
        )
    total, expected = int(counts.sum()), frames * channel_count
    if total < expected:
        raise RecordingError(
            f"{where}, line {len(lines)}: the file ends after {total // max(channel_count, 1)} "
            f"of the {frames} frames that 'Frames:' announces ({total} of {expected} values)"
        )
    if total > expected:
        raise RecordingError(
            f"{where}, line {line_of(expected)}: more values than the {frames} frames of "
            f"{channel_count} channels that 'Frames:' and the HIERARCHY announce"
        )
    tokens = [token for row in rows for token in row]
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(i for i, token in enumerate(tokens) if not _is_number(token))
        raise RecordingError(
            f"{where}, line {line_of(bad)}: {tokens[bad]!r} is not a number"
        ) from None
    finite = np.isfinite(values)
    if not finite.all():
        bad = int(np.argmin(finite))
        raise RecordingError(f"{where}, line {line_of(bad)}: non-finite value {tokens[bad]!r}")
    return frame_time, values.reshape(frames, channel_count)


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def read_bvh_string(text: str, source: str | None = None) -> Bvh:
    """Parse BVH text (any line endings, tabs or spaces); ``source`` names it in errors."""
    where = source or "<bvh>"
    lines = text.lstrip("\ufeff").splitlines()
    motion_at = next((k for k, line in enumerate(lines) if line.split()[:1] == ["MOTION"]), None)
    if motion_at is None:
        raise RecordingError(f"{where}, line {len(lines) or 1}: no MOTION section")
    if lines[motion_at].split() != ["MOTION"]:
        raise RecordingError(f"{where}, line {motion_at + 1}: 'MOTION' must stand alone")
    names, parents, offsets, channels, is_end = _parse_hierarchy(where, lines[:motion_at])
    frame_time, motion = _parse_motion(where, lines, motion_at + 1, sum(len(c) for c in channels))
    return Bvh(
        names=tuple(names),
        parents=np.array(parents, dtype=np.intp),
        offsets=np.array(offsets).reshape(-1, 3),
        channels=tuple(channels),
        is_end=np.array(is_end, dtype=bool),
        frame_time=frame_time,
        motion=motion,
        source=source,
    )


def read_bvh(path: str | Path) -> Bvh:
    """Read a BVH file (see :func:`read_bvh_string`)."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as err:
        raise RecordingError(f"{path}: cannot read the file ({err.strerror or err})") from err
    except UnicodeDecodeError as err:
        raise RecordingError(f"{path}: not a text file (byte {err.start} is not UTF-8)") from err
    return read_bvh_string(text, source=str(path))


# --------------------------------------------------------------------------------------------
# Writing


def bvh_string(bvh: Bvh, precision: int = 6) -> str:
    """The BVH text of ``bvh``: numbers with ``precision`` significant digits (``%g``), the
    frame time exactly; End Sites are written as ``End Site`` blocks (their names are not
    stored in the format, so reading back names them ``<parent>_End``)."""
    if not (isinstance(precision, int) and 1 <= precision <= 17):
        raise InputError(f"precision must be an integer in 1..17, got {precision!r}")
    fmt = f"%.{precision}g"
    out = ["HIERARCHY"]
    path: list[int] = []
    for j, parent in enumerate(bvh.parents):
        while path and path[-1] != parent:
            path.pop()
            out.append("\t" * len(path) + "}")
        tab = "\t" * len(path)
        offset = " ".join(fmt % v for v in bvh.offsets[j])
        if bvh.is_end[j]:
            out += [f"{tab}End Site", f"{tab}{{", f"{tab}\tOFFSET {offset}"]
        else:
            out += [f"{tab}{'ROOT' if parent < 0 else 'JOINT'} {bvh.names[j]}", f"{tab}{{"]
            out.append(f"{tab}\tOFFSET {offset}")
            out.append(
                f"{tab}\t" + " ".join(["CHANNELS", str(len(bvh.channels[j])), *bvh.channels[j]])
            )
        path.append(j)
    while path:
        path.pop()
        out.append("\t" * len(path) + "}")
    out += ["MOTION", f"Frames: {bvh.frames}", f"Frame Time: {bvh.frame_time!r}"]
    rows = io.StringIO()
    np.savetxt(rows, bvh.motion, fmt=fmt, delimiter=" ")
    return "\n".join(out) + "\n" + rows.getvalue()


def write_bvh(path: str | Path, bvh: Bvh, precision: int = 6) -> None:
    """Write ``bvh`` to ``path``; :func:`read_bvh` gives back the values rounded to
    ``precision`` significant digits (exactly, and a second write is byte-identical)."""
    Path(path).write_text(bvh_string(bvh, precision))


# --------------------------------------------------------------------------------------------
# Units and axes


def _words(bvh: Bvh, words: tuple[str, ...]) -> np.ndarray:
    """Which joints' names contain one of ``words`` (case-insensitive; namespace prefixes
    such as ``mixamorig:`` are dropped)."""
    bare = [name.rsplit(":", 1)[-1].lower() for name in bvh.names]
    return np.array([any(w in name for w in words) for name in bare], dtype=bool)


def _first_match(bvh: Bvh, words: tuple[str, ...]) -> np.ndarray:
    """Joints matching the first of ``words`` that any joint matches (``head`` before ``neck``)."""
    for word in words:
        hits = _words(bvh, (word,))
        if hits.any():
            return hits
    return np.zeros(bvh.joint_count, dtype=bool)


def _children(bvh: Bvh) -> list[list[int]]:
    children: list[list[int]] = [[] for _ in bvh.names]
    for j, parent in enumerate(bvh.parents):
        if parent >= 0:
            children[parent].append(j)
    return children


def _below(bvh: Bvh, marked: np.ndarray) -> np.ndarray:
    """Joints that are marked or have a marked ancestor."""
    out = marked.copy()
    for j, parent in enumerate(bvh.parents):
        out[j] |= parent >= 0 and out[parent]
    return out


def _branch_point(bvh: Bvh) -> int:
    """The first joint below the (first) root with more than one child: the pelvis of a
    human skeleton, also when the file root is a placement joint such as Bandai's
    ``joint_Root``. The root itself when the skeleton never branches."""
    children, j = _children(bvh), 0
    while len(children[j]) == 1:
        j = children[j][0]
    return j if children[j] else 0


def _chain_lengths(bvh: Bvh) -> np.ndarray:
    """``(J,)``: summed rest-pose bone lengths from the root down to each joint (the root's own
    OFFSET, a placement, not a bone, is left out)."""
    lengths = np.linalg.norm(bvh.offsets, axis=1)
    out = np.zeros(bvh.joint_count)
    for j, parent in enumerate(bvh.parents):
        if parent >= 0:
            out[j] = out[parent] + lengths[j]
    return out


def standing_height(bvh: Bvh) -> float:
    """The skeleton's standing height in file units, from its rest-pose bone lengths.

    With head-like (``head``, else ``neck``) and foot-like (``foot``, ``toe``, ``ankle``) joint
    names: the longest chain to a leaf below a head joint plus the longest chain to a leaf below
    a foot joint, both measured from their common ancestor (the pelvis). A chain sums bone
    lengths, so a bent rest pose (Bandai's bones all lie along +x) gives the same answer as a
    T-pose. (With only ``neck`` names and arms hanging from the neck, a hand may count as the
    head.) Without such names: the two longest chains below the first branching joint, which
    overestimates a human (the arm chain is longer than the trunk) and may then fall outside
    every unit of :func:`units`.
    """
    chains, leaves = _chain_lengths(bvh), np.array([not c for c in _children(bvh)])
    heads = leaves & _below(bvh, _first_match(bvh, _HEAD_WORDS))
    feet = leaves & _below(bvh, _words(bvh, _FOOT_WORDS))
    if heads.any() and feet.any():
        head = int(np.flatnonzero(heads)[np.argmax(chains[heads])])
        foot = int(np.flatnonzero(feet)[np.argmax(chains[feet])])
        common = _common_ancestor(bvh, head, foot)
        return float(chains[head] + chains[foot] - (2 * chains[common] if common >= 0 else 0.0))
    branch = _branch_point(bvh)
    longest = []
    for child in _children(bvh)[branch]:
        subtree = np.zeros(bvh.joint_count, dtype=bool)
        subtree[child] = True
        longest.append(chains[leaves & _below(bvh, subtree)].max() - chains[branch])
    return float(sum(sorted(longest)[-2:]))


def _common_ancestor(bvh: Bvh, a: int, b: int) -> int:
    """The deepest joint above (or equal to) both ``a`` and ``b``; -1 when they lie in
    different root trees."""
    ancestors = set()
    while a >= 0:
        ancestors.add(a)
        a = int(bvh.parents[a])
    while b >= 0 and b not in ancestors:
        b = int(bvh.parents[b])
    return b


def units(bvh: Bvh) -> tuple[str, float]:
    """The file's length unit and its size in metres: the one of :data:`UNITS` that puts
    :func:`standing_height` into :data:`HEIGHT_RANGE_M` (at most one can)."""
    height = standing_height(bvh)
    low, high = HEIGHT_RANGE_M
    for name, metres in UNITS:
        if low <= height * metres <= high:
            return name, metres
    raise RecordingError(
        f"{bvh.source or '<bvh>'}: cannot tell the length unit: the skeleton is {height:.4g} file "
        f"units tall, which is no human height ({low}-{high} m) in any of "
        f"{', '.join(n for n, _ in UNITS)}; pass the scale (metres per file unit) explicitly"
    )


def up_axis(bvh: Bvh) -> np.ndarray:
    """``(3, 3)`` proper rotation taking file axes to pinkp's world (z up).

    The rest pose cannot tell (Bandai's has every bone along +x), so the motion does: the up
    axis is the coordinate axis (with sign) of the mean over frames of head-like joints minus
    foot-like joints; without feet, of head-like joints minus the pelvis (the first branching
    joint); without either or without frames, +y (the BVH convention). The rotation is the
    cyclic permutation bringing that axis to +z (y up: new x = old z, new y = old x,
    new z = old y); a negative axis also flips new y, keeping the determinant +1.
    """
    return _up_axis_from(bvh, bvh.global_poses()[0])


def _up_axis_from(bvh: Bvh, positions: np.ndarray) -> np.ndarray:
    heads, feet = _first_match(bvh, _HEAD_WORDS), _words(bvh, _FOOT_WORDS)
    up = np.array([0.0, 1.0, 0.0])
    if bvh.frames and heads.any():
        low = positions[:, feet].mean(1) if feet.any() else positions[:, _branch_point(bvh)]
        direction = (positions[:, heads].mean(1) - low).mean(0)
        if np.abs(direction).max() > 0:
            up = direction
    axis = int(np.argmax(np.abs(up)))
    sign = 1.0 if up[axis] > 0 else -1.0
    rotation = np.zeros((3, 3))
    rotation[0, (axis + 1) % 3] = 1.0
    rotation[1, (axis + 2) % 3] = sign
    rotation[2, axis] = sign
    return rotation


def world_poses(
    bvh: Bvh, scale: float | None = None, axes: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Global joint poses in metres and pinkp world axes: positions ``(F, J, 3) = scale * A p``
    and rotations ``(F, J, 3, 3) = A R`` (joint frames whose axes are still the file's
    joint-local axes, expressed in the new world). ``scale`` (metres per file unit) defaults
    to :func:`units`, ``axes`` (``A``) to :func:`up_axis`."""
    if scale is None:
        scale = units(bvh)[1]
    elif not (isinstance(scale, Real) and np.isfinite(scale) and scale > 0):
        raise InputError(f"scale must be a positive number of metres per file unit, got {scale}")
    positions, rotations = bvh.global_poses()
    if axes is None:
        axes = _up_axis_from(bvh, positions)
    else:
        axes = np.asarray(axes, dtype=np.float64)
        if axes.shape != (3, 3) or not (
            np.allclose(axes @ axes.T, np.eye(3), atol=1e-9) and np.linalg.det(axes) > 0
        ):
            raise InputError(f"axes must be a 3x3 rotation matrix (det +1), got {axes.tolist()}")
    return scale * positions @ axes.T, axes @ rotations


__all__ = [
    "CHANNEL_NAMES",
    "HEIGHT_RANGE_M",
    "UNITS",
    "Bvh",
    "bvh_string",
    "read_bvh",
    "read_bvh_string",
    "standing_height",
    "units",
    "up_axis",
    "world_poses",
    "write_bvh",
]
