"""Exceptions raised by pinkp. Every one derives from :class:`PinkpError`, and also from the
built-in exception a Python user would expect (``ValueError``, ``KeyError``, ...), so both
``except pinkp.PinkpError`` and ``except ValueError`` work.

The Rust extension raises these classes directly (the mapping lives in one place,
``crates/pinkp_kin/src/python/errors.rs``).
"""

from __future__ import annotations


class PinkpError(Exception):
    """Base class of every error raised by pinkp."""


class UrdfError(PinkpError, ValueError):
    """The URDF is malformed XML or not a valid kinematic tree (the message names the line,
    link or joint)."""


class UrdfFileNotFoundError(PinkpError, FileNotFoundError):
    """The URDF file does not exist."""


class UrdfReadError(PinkpError, OSError):
    """The URDF file exists but cannot be read."""


class UnknownNameError(PinkpError, KeyError):
    """A joint, link or sensor frame name is not in the model."""

    def __str__(self) -> str:  # KeyError would print the repr of the message
        return str(self.args[0]) if self.args else ""


class InputError(PinkpError, ValueError):
    """Arrays of the wrong shape, non-finite values, or a base pose that is not a rigid
    transform."""


class StreamGapError(InputError):
    """More frames are missing before a run-time step than the stream can bridge with its own
    predictions: the stream must be reset (:meth:`pinkp.runtime.Stream.reset`)."""


class DatasetError(PinkpError, ValueError):
    """A dataset folder, its manifest, statistics or one of its sequences is missing pieces or
    inconsistent (the message names the folder or file)."""


class DatasetNotFoundError(PinkpError, FileNotFoundError):
    """The folder is not a pinkp dataset (it has no ``manifest.json``)."""


class OutputFolderError(PinkpError, FileExistsError):
    """An output folder exists and is neither empty nor a pinkp dataset, so nothing was
    written or deleted there."""


class ResourceNotFoundError(PinkpError, FileNotFoundError):
    """A file that ships with pinkp (a default URDF, a configuration, the sample recording) is
    missing: a broken install, or a checkout whose symlinks were not checked out."""


class RecordingError(PinkpError, ValueError):
    """A motion recording (BVH, MVNX) is malformed or cannot be used; the message names the
    file and, where it can, the line or element."""


__all__ = [
    "DatasetError",
    "DatasetNotFoundError",
    "InputError",
    "OutputFolderError",
    "PinkpError",
    "RecordingError",
    "ResourceNotFoundError",
    "StreamGapError",
    "UnknownNameError",
    "UrdfError",
    "UrdfFileNotFoundError",
    "UrdfReadError",
]
