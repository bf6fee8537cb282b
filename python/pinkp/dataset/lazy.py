"""Windows read from disk on demand: the frame store behind ``WindowDataset(..., lazy=True)``.

The in-memory :class:`~pinkp.dataset.windows.WindowDataset` reads every sequence's parquet file
and concatenates the frames into whole-dataset tensors; a dataset larger than memory cannot be
trained on that way. The lazy one keeps on disk what those tensors hold and reads each batch's
windows from there.

**The cache.** On first use each sequence's arrays — exactly those the in-memory path reads
(``WindowDataset._read``: float32 network inputs and joint targets, float64 physics targets) —
are converted once into one cache file per sequence, under
``<dataset folder>/.cache/windows-<key>/<sequence file>.rows``, where ``key`` hashes what the
arrays depend on besides the parquet file: the cache format, the schema version, the predicted
joints, the IMU links and the loss links (a folder that cannot be written falls back to the
user cache folder, ``$XDG_CACHE_HOME/pinkp/windows/``). A file is a small JSON header and then
the frames as *rows*: one record per frame holding every array of that frame (a numpy
structured dtype, :func:`row_dtype`). A window is then one contiguous run of rows of one
sequence (windows never cross sequences), read with a single ``pread``: a batch of ``B``
windows costs ``B`` system calls, and the copy out of the rows into the batch's tensors is the
same amount of memory traffic as the in-memory gather.

Why preads and not memory maps: the pages of a memory map that a process touches count in its
resident set (and an epoch of random windows touches all of them), so memory maps make the
peak RSS grow to the size of the dataset; a ``pread`` copies from the kernel's page cache into
the batch's buffer, which the kernel may drop again under pressure, and the process holds only
the batch. The open files are a bounded LRU (:data:`MAX_OPEN`), so a dataset of thousands of
sequences does not run into the limit on open files.

**Integrity.** A file is written to a temporary name in its folder and renamed over its place
once complete, so a killed conversion never leaves a half-written cache file (its temporary
file is deleted by a later conversion once it is an hour old). The header records the parquet
file the rows came from (size, modification time and inode: a rewritten sequence, which
:func:`pinkp.dataset.schema.write_sequence` replaces by renaming, gets a new one), the row
layout, the subject's context joints, the frame count and a CRC-32 of the rows. Opening a
dataset checks every file it needs against these (a streaming pass over the cache, about
2 GB/s): a file that is missing or stale is converted again, one that is truncated or does not
match its checksum is converted again with a warning naming it. A file that shrinks while a
dataset reads it raises :class:`~pinkp.errors.DatasetError` naming it.

**Context joints.** Which of a subject's context joints move (``WindowDataset._load``) is
decided from each sequence's flag per context column, computed while converting it and kept in
the header, so opening a dataset never reads the frames for it.

**Loop buffers.** The closed-loop buffers of training (:meth:`WindowDataset.set_loop_buffers`)
go to an unnamed temporary file next to the cache (:class:`LoopBuffers`, deleted by the kernel
when it is closed or the process ends) and are read with the windows, one ``pread`` each.
"""

from __future__ import annotations

import collections
import hashlib
import json
import os
import struct
import tempfile
import time
import warnings
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pinkp.dataset import schema
from pinkp.errors import DatasetError, InputError

#: Bumped whenever what a cache file holds or how it is laid out changes.
CACHE_FORMAT = 1
#: The cache files' first bytes; then the header's length (little-endian u64) and the header.
MAGIC = b"PINKPROW"
_PREFIX = struct.Struct("<8sQ")
#: The rows start at a multiple of this many bytes from the start of the file.
_ALIGN = 64
#: The most cache files a store keeps open at once (least recently used closed first).
MAX_OPEN = 128
#: A conversion's temporary file older than this (seconds) was left by a killed one.
_STALE_TEMP = 3600.0
#: Bytes per read of the streaming passes (checksums, loop buffers).
_IO_CHUNK = 1 << 23

#: A row's fields: ``(name, numpy dtype string, shape per frame)``.
Fields = Sequence[tuple[str, str, tuple[int, ...]]]
#: What converts one sequence: its parquet file and context joints to its arrays by field name.
Reader = Callable[[Path, Sequence[str]], Mapping[str, np.ndarray]]
#: Which context columns of one sequence move, from its arrays.
Moving = Callable[[Mapping[str, np.ndarray]], np.ndarray]


def row_dtype(fields: Fields) -> np.dtype:
    """The structured dtype of one frame's row (fields aligned to their size, so the float64
    fields after the float32 ones stay aligned)."""
    return np.dtype([(name, dtype, tuple(shape)) for name, dtype, shape in fields], align=True)


def cache_key(joints: Sequence[str], imu_links: Sequence[str], links: Sequence[str]) -> str:
    """The name of a dataset folder's cache of windows over ``joints``, ``imu_links`` and
    ``links``: what a sequence's arrays depend on besides its parquet file (the subject's
    context joints are checked per file)."""
    text = json.dumps(
        {
            "format": CACHE_FORMAT,
            "schema": schema.SCHEMA_VERSION,
            "joints": list(joints),
            "imu_links": list(imu_links),
            "links": list(links),
        },
        sort_keys=True,
    )
    return "windows-" + hashlib.sha256(text.encode()).hexdigest()[:16]


def cache_folder(folder: Path, key: str) -> Path:
    """Where the cache ``key`` of the dataset ``folder`` lives: ``<folder>/.cache/<key>``, or,
    where that folder cannot be written (a dataset shipped read-only), under the user cache
    folder, named by the dataset folder's resolved path."""
    local = Path(folder) / ".cache" / key
    try:
        local.mkdir(parents=True, exist_ok=True)
        if os.access(local, os.W_OK):
            return local
    except OSError:
        pass
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    name = hashlib.sha256(str(Path(folder).resolve()).encode()).hexdigest()[:16]
    user = base / "pinkp" / "windows" / f"{name}-{key}"
    try:
        user.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DatasetError(
            f"cannot create a window cache for {folder} in {local} or {user}: {e}"
        ) from None
    return user


# -- one cache file -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Source:
    """One sequence to cache: its parquet file, its cache file, the subject's context joints
    (the columns of ``s_context`` and ``sdot_context``, in that order) and the row layout."""

    parquet: Path
    cache: Path
    context: tuple[str, ...]
    fields: tuple[tuple[str, str, tuple[int, ...]], ...]

    def identity(self) -> dict:
        """What the cache file must have been made from to be current."""
        try:
            stat = self.parquet.stat()
        except OSError as e:
            raise DatasetError(f"sequence file {self.parquet} is missing: {e}") from None
        return {
            "format": CACHE_FORMAT,
            "source": {"size": stat.st_size, "mtime_ns": stat.st_mtime_ns, "inode": stat.st_ino},
            "context": list(self.context),
            "fields": [[n, d, list(s)] for n, d, s in self.fields],
        }


def read_header(path: Path) -> dict:
    """The header of a cache file; :class:`~pinkp.errors.DatasetError` if it has none."""
    try:
        with open(path, "rb") as f:
            prefix = f.read(_PREFIX.size)
            if len(prefix) < _PREFIX.size:
                raise DatasetError(f"{path} is truncated: no header")
            magic, length = _PREFIX.unpack(prefix)
            if magic != MAGIC or length > 1 << 24:
                raise DatasetError(f"{path} is not a pinkp window cache file")
            text = f.read(length)
    except OSError as e:
        raise DatasetError(f"cannot read the cache file {path}: {e}") from None
    try:
        header = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise DatasetError(f"{path} has a damaged header") from None
    if not isinstance(header, dict) or not {"frames", "offset", "crc32", "moving"} <= header.keys():
        raise DatasetError(f"{path} has a damaged header")
    return header


def check(path: Path, header: Mapping, itemsize: int) -> None:
    """Raises :class:`~pinkp.errors.DatasetError` unless the cache file ``path`` holds all the
    rows its ``header`` promises, matching their checksum (read in one streaming pass)."""
    expected = header["offset"] + header["frames"] * itemsize
    size = path.stat().st_size
    if size != expected:
        raise DatasetError(f"{path} is truncated: {size} bytes, its header promises {expected}")
    crc, chunk = 0, bytearray(_IO_CHUNK)
    with open(path, "rb", buffering=0) as f:
        f.seek(header["offset"])
        while n := f.readinto(chunk):
            crc = zlib.crc32(memoryview(chunk)[:n], crc)
    if crc != header["crc32"]:
        raise DatasetError(f"{path} is corrupt: its rows do not match their checksum")


def convert(source: Source, read: Reader, moving: Moving) -> dict:
    """Writes the cache file of one sequence from its parquet file (atomically: a temporary
    file renamed into place) and returns its header."""
    # The file's identity before it is read: one rewritten meanwhile is converted again.
    identity = source.identity()
    arrays = read(source.parquet, source.context)
    frames = len(arrays[source.fields[0][0]])
    rows = np.zeros(frames, row_dtype(source.fields))  # zeros: the padding is written as 0
    for name, _, shape in source.fields:
        if arrays[name].shape != (frames, *shape):
            raise DatasetError(
                f"{source.parquet}: {name} is {arrays[name].shape}, the cache expects "
                f"{(frames, *shape)}"
            )
        # The cast is the in-memory path's: float64 as read, then the row's dtype.
        rows[name] = arrays[name]
    payload = rows.view(np.uint8)
    header = identity | {
        "frames": frames,
        "moving": [bool(m) for m in moving(arrays)],
        "crc32": zlib.crc32(payload),
    }
    # The offset is part of the header: grow it until the header fits before the rows.
    header["offset"] = 0
    while True:
        text = json.dumps(header, sort_keys=True).encode()
        offset = -(-(_PREFIX.size + len(text)) // _ALIGN) * _ALIGN
        if offset == header["offset"]:
            break
        header["offset"] = offset
    source.cache.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(source.cache.parent)
    fd, tmp = tempfile.mkstemp(
        dir=source.cache.parent, prefix=source.cache.name + ".", suffix=".tmp"
    )
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(_PREFIX.pack(MAGIC, len(text)) + text)
            f.write(b"\0" * (offset - _PREFIX.size - len(text)))
            f.write(payload)
        # As readable as the sequence it was made from (mkstemp's files are the owner's alone).
        os.chmod(tmp, source.parquet.stat().st_mode & 0o666)
        # No fsync: a file damaged by a power cut fails its checksum and is converted again.
        os.replace(tmp, source.cache)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return header


def _remove_stale_temporaries(folder: Path) -> None:
    """Deletes the temporary files of conversions that were killed (an hour old or more; a
    younger one may be another process's conversion in progress)."""
    now = time.time()
    for path in folder.glob("*.tmp"):
        try:
            if now - path.stat().st_mtime > _STALE_TEMP:
                path.unlink()
        except OSError:
            pass  # removed meanwhile by another process


def _current(source: Source, itemsize: int) -> tuple[dict | None, str | None]:
    """The header of ``source``'s cache file if it is current and whole; else ``None`` and, for
    a damaged file (not merely missing or made from other inputs), why."""
    if not source.cache.is_file():
        return None, None
    try:
        header = read_header(source.cache)
        if {k: header.get(k) for k in ("format", "source", "context", "fields")} != (
            source.identity()
        ):
            return None, None
        check(source.cache, header, itemsize)
    except DatasetError as e:
        return None, str(e)
    return header, None


# -- the store ----------------------------------------------------------------------------------


class FrameStore:
    """The cached rows of a dataset's sequences, read a window (a run of rows) at a time.

    Build it with :meth:`open`. :attr:`frames` and :attr:`moving` are each sequence's frame
    count and moving-context flags; :meth:`read` gathers windows, :meth:`sequence` one
    sequence's rows."""

    def __init__(self, sources: Sequence[Source], headers: Sequence[Mapping]):
        self.paths = [s.cache for s in sources]
        self.dtypes = [row_dtype(s.fields) for s in sources]
        self.frames = np.array([h["frames"] for h in headers], dtype=np.int64)
        self.moving = [np.array(h["moving"], dtype=bool) for h in headers]
        self._offsets = [int(h["offset"]) for h in headers]
        self._open: collections.OrderedDict[int, int] = collections.OrderedDict()

    @classmethod
    def open(
        cls, sources: Sequence[Source], read: Reader, moving: Moving, progress: bool = True
    ) -> FrameStore:
        """The store of ``sources``: each cache file checked, and converted (with ``read`` and
        ``moving``) where it is missing, stale or damaged."""
        headers: list[dict | None] = []
        todo = []
        bar = tqdm(sources, desc="checking the window cache", unit="seq", disable=not progress)
        for i, source in enumerate(bar):
            header, damage = _current(source, row_dtype(source.fields).itemsize)
            if damage:
                warnings.warn(f"converting again: {damage}", stacklevel=3)
            if header is None:
                todo.append(i)
            headers.append(header)
        bar.close()
        for i in tqdm(todo, desc="caching windows", unit="seq", disable=not progress or not todo):
            headers[i] = convert(sources[i], read, moving)
        return cls(sources, headers)

    def _fd(self, sequence: int) -> int:
        """An open descriptor of the sequence's cache file (at most :data:`MAX_OPEN` kept)."""
        fd = self._open.get(sequence)
        if fd is not None:
            self._open.move_to_end(sequence)
            return fd
        if len(self._open) >= MAX_OPEN:
            os.close(self._open.popitem(last=False)[1])
        try:
            fd = os.open(self.paths[sequence], os.O_RDONLY)
        except OSError as e:
            raise DatasetError(f"cannot open the cache file {self.paths[sequence]}: {e}") from None
        self._open[sequence] = fd
        return fd

    def read(
        self,
        sequences: np.ndarray,
        first: np.ndarray,
        count: int,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """``(B, count)`` rows: for each ``i`` the rows ``first[i] .. first[i] + count - 1`` of
        the sequence ``sequences[i]``, every one of them of the same row dtype; into ``out``
        (``(B, count)`` of that dtype, C-contiguous) where given."""
        dtype = self.dtypes[int(sequences[0])] if len(sequences) else np.dtype(np.uint8)
        shape = (len(sequences), count)
        if out is None:
            out = np.empty(shape, dtype)
        elif out.shape != shape or out.dtype != dtype or not out.flags.c_contiguous:
            raise InputError(f"out must be C-contiguous {shape} rows of {dtype}")
        raw = out.view(np.uint8).reshape(len(sequences), -1)
        # Sequence by sequence, so one descriptor serves all of a sequence's windows.
        order = np.argsort(sequences, kind="stable")
        for sequence, rows in _runs(sequences, order):
            fd, base = self._fd(sequence), self._offsets[sequence]
            for i, start in zip(rows.tolist(), first[rows].tolist(), strict=True):
                if not _pread(fd, raw[i], base + start * dtype.itemsize):
                    raise DatasetError(
                        f"the cache file {self.paths[sequence]} is truncated: build the "
                        "dataset again to convert it again"
                    )
        return out

    def sequence(self, sequence: int) -> np.ndarray:
        """All rows of one sequence."""
        start = np.zeros(1, dtype=np.int64)
        return self.read(np.array([sequence]), start, int(self.frames[sequence]))[0]

    def close(self) -> None:
        """Closes the open cache files (reading again reopens them)."""
        open_files = getattr(self, "_open", None)  # None: __init__ failed before it
        while open_files:
            os.close(open_files.popitem()[1])

    def __del__(self) -> None:
        self.close()

    def __getstate__(self) -> dict:
        # Descriptors do not travel to another process: it opens its own.
        return self.__dict__ | {"_open": collections.OrderedDict()}


def _pread(fd: int, buffer: np.ndarray, offset: int) -> bool:
    """Fills ``buffer`` (bytes) from ``offset`` of the file; ``False`` if the file ends first.
    One system call but for a read the kernel splits (over 2 GB, or interrupted)."""
    n = os.preadv(fd, [buffer], offset)
    while n < len(buffer):
        more = os.preadv(fd, [buffer[n:]], offset + n)
        if more == 0:
            return False
        n += more
    return True


def _runs(keys: np.ndarray, order: np.ndarray):
    """``(key, indices)`` for each distinct value of ``keys``, ``order`` sorting them."""
    sorted_keys = keys[order]
    cuts = np.flatnonzero(np.diff(sorted_keys)) + 1
    for chunk in np.split(order, cuts):
        if len(chunk):
            yield int(keys[chunk[0]]), chunk


# -- loop buffers -------------------------------------------------------------------------------


class LoopBuffers:
    """The closed-loop buffers ``s`` and ``sdot`` of a dataset's frames ``(frames, n)`` each, on
    disk: one float32 row ``(2, n)`` per frame in an unnamed temporary file in ``folder``,
    which the kernel deletes when it is closed (or the process ends)."""

    def __init__(self, s: torch.Tensor, sdot: torch.Tensor, folder: Path):
        self.n = s.shape[1]
        self._row = 2 * self.n * 4
        # Open as long as the buffers are in use: closing it deletes them.
        self._file = tempfile.TemporaryFile(dir=folder)  # noqa: SIM115
        step = max(1, _IO_CHUNK // self._row)
        for start in range(0, len(s), step):
            rows = torch.stack([s[start : start + step], sdot[start : start + step]], 1)
            self._file.write(rows.float().contiguous().numpy().tobytes())
        self._file.flush()

    def read(self, first: np.ndarray, count: int) -> np.ndarray:
        """``(B, count, 2, n)``: the rows ``first[i] .. first[i] + count - 1`` (dataset frames)."""
        out = np.empty((len(first), count, 2, self.n), np.float32)
        raw = out.view(np.uint8).reshape(len(first), -1)
        fd = self._file.fileno()
        for i, start in enumerate(first.tolist()):
            if not _pread(fd, raw[i], start * self._row):
                raise InputError("the loop buffers end before the dataset's frames")
        return out

    def __getstate__(self) -> dict:
        raise InputError(
            "a lazy WindowDataset with loop buffers cannot be sent to another process (they "
            "are an unnamed temporary file): set them in that process, or fork"
        )
