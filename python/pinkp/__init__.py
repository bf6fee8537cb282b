"""PINKP: physics-informed human whole-body kinematics prediction from sparse IMUs."""

import os as _os
import sys as _sys

# torch's OpenMP threads spin for a long while after each operation and starve the Rust
# kinematics threads that run between them (measured: the physics losses run 2x slower). A
# short spin lets them sleep. It must be set before torch loads; the user's value wins.
if "torch" not in _sys.modules:
    _os.environ.setdefault("GOMP_SPINCOUNT", "10000")

from pinkp.errors import (
    DatasetError,
    DatasetNotFoundError,
    InputError,
    OutputFolderError,
    PinkpError,
    RecordingError,
    ResourceNotFoundError,
    StreamGapError,
    UnknownNameError,
    UrdfError,
    UrdfFileNotFoundError,
    UrdfReadError,
)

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
__version__ = "0.1.0"
