"""Where a dataset may be written, and how it is published: the one place that decides it, for
the synthesiser and the importers alike, so a mistyped ``--out`` never deletes a user's files.

An output folder may be written only if it does not exist, is empty, or is a pinkp dataset
(it holds ``manifest.json``); anything else raises :class:`~pinkp.errors.OutputFolderError`
before anything is created or deleted. A dataset is built in a staging folder
``<out>.partial`` next to the output and published at the end: an old dataset at ``out`` is
replaced only then (moved into a private hidden folder, the staging folder renamed over, the old
one deleted), so an interrupted run leaves the previous dataset intact.

A staging folder is ours only if it holds the marker file :data:`MARKER`, which
:func:`begin_output` writes first and :func:`publish` removes last. A stale ``<out>.partial``
with the marker (a run that was killed) is deleted and rebuilt; one without it is someone
else's and is refused, untouched. Two runs writing the same output at the same time are not
supported. An output that is a symbolic link to a folder is resolved: the dataset is written
where the link points.

>>> with output_folder(out) as staging:       # doctest: +SKIP
...     write_everything_into(staging)
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from pinkp.dataset.schema import MANIFEST
from pinkp.errors import OutputFolderError

#: Written into a staging folder first, so a stale one is recognised as ours.
MARKER = ".pinkp-staging"
STAGING_SUFFIX = ".partial"


def staging_folder(out: Path) -> Path:
    """``<out>.partial``, next to ``out``."""
    return out.with_name(out.name + STAGING_SUFFIX)


def check_output(out: str | Path) -> Path:
    """``out`` as a path if a dataset may be written there; else
    :class:`~pinkp.errors.OutputFolderError`, and nothing touched."""
    out = Path(out)
    if out.is_symlink() and out.is_dir():
        out = out.resolve()  # write where the link points; the link itself stays
    if out.exists() and not out.is_dir():
        raise OutputFolderError(f"output {out} exists and is not a folder; nothing was written")
    if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST).is_file():
        raise OutputFolderError(
            f"output folder {out} is neither empty nor a pinkp dataset (no {MANIFEST}); "
            "nothing was written or deleted: choose another folder or empty it"
        )
    staging = staging_folder(out)
    if (staging.exists() or staging.is_symlink()) and not (
        staging.is_dir() and not staging.is_symlink() and (staging / MARKER).is_file()
    ):
        raise OutputFolderError(
            f"{staging} exists and is not a pinkp staging folder (no {MARKER}); "
            "nothing was written or deleted: remove it or choose another output"
        )
    return out


def begin_output(out: str | Path) -> Path:
    """Checks ``out`` (:func:`check_output`) and returns a fresh, marked staging folder next to
    it (a stale one of ours is deleted first)."""
    out = check_output(out)
    staging = staging_folder(out)
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    (staging / MARKER).write_text("a pinkp dataset being written; safe to delete\n")
    return staging


def publish(staging: Path, out: str | Path) -> Path:
    """Moves the finished ``staging`` folder to ``out``, replacing an old dataset there, and
    returns ``out``. ``out`` is checked again, in case it changed while the dataset was built."""
    out = check_output(out)
    if not (staging / MARKER).is_file():
        raise OutputFolderError(f"{staging} is not a pinkp staging folder (no {MARKER})")
    (staging / MARKER).unlink()
    if not out.exists():
        staging.replace(out)
        return out
    # The old dataset (or empty folder) goes into a private folder first, so the replacement
    # never collides with a name that someone else's file could have.
    trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    out.replace(trash / out.name)
    staging.replace(out)
    shutil.rmtree(trash)
    return out


@contextmanager
def output_folder(out: str | Path) -> Iterator[Path]:
    """:func:`begin_output`, then :func:`publish` when the block ends normally; when it
    raises, the staging folder is deleted and ``out`` is left as it was."""
    staging = begin_output(out)
    try:
        yield staging
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    publish(staging, out)
