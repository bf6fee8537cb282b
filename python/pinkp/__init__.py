"""PINKP: physics-informed human whole-body kinematics prediction from sparse IMUs."""

from pinkp.errors import (
    InputError,
    PinkpError,
    UnknownNameError,
    UrdfError,
    UrdfFileNotFoundError,
    UrdfReadError,
)

__all__ = [
    "InputError",
    "PinkpError",
    "UnknownNameError",
    "UrdfError",
    "UrdfFileNotFoundError",
    "UrdfReadError",
]
__version__ = "0.1.0"
