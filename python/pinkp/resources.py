"""The files that ship with pinkp: the default human URDFs (``urdf/``), the run configurations
(``configs/``) and the sample recording (``data/sample/``).

The repository's top-level folders are the only copy in git. ``pinkp/_resources/`` holds one
symlink to each of them, so a source checkout (and an editable install) reads the top-level
files through the links, and ``maturin build`` copies the files behind the links into the
wheel at the same place (``[tool.maturin] include`` in ``pyproject.toml``), so an installed
package reads its own copies. Either way the path is ``pinkp/_resources/<folder>/...``.
"""

from __future__ import annotations

from pathlib import Path

from pinkp.errors import ResourceNotFoundError

ROOT = Path(__file__).parent / "_resources"


def resource(*parts: str) -> Path:
    """The path of a shipped file or folder, e.g. ``resource("urdf", "human_66dof.urdf")``;
    :class:`~pinkp.errors.ResourceNotFoundError` naming it if it is missing."""
    path = ROOT.joinpath(*parts)
    if not path.exists():
        raise ResourceNotFoundError(
            f"the pinkp resource {'/'.join(parts)} is missing ({path}): reinstall pinkp, or in "
            "a source checkout make sure git checked out the symlinks in python/pinkp/_resources"
        )
    return path.resolve()


def default_urdf() -> Path:
    """The shipped 66-DoF human model ``urdf/human_66dof.urdf`` (1.78 m, 75 kg, made by
    :mod:`pinkp.humanmodel`; ``urdf/human_48dof.urdf`` ships too)."""
    return resource("urdf", "human_66dof.urdf")


def sample_dataset() -> Path:
    """The sample recording ``data/sample/``: a small synthetic dataset folder (docs/design.md §4)
    made
    by ``scripts/make_sample.py``."""
    return resource("data", "sample")
