"""README tables written by the commands that measured them: :func:`write_block` replaces the
text between ``<!-- NAME:start -->`` and ``<!-- NAME:end -->`` in a Markdown file, so a table is
regenerated, never copied by hand (``python -m pinkp.evaluate --markdown``,
``benchmarks/real_motion.py --markdown``)."""

from __future__ import annotations

import re
from pathlib import Path

from pinkp.errors import InputError


def write_block(path: str | Path, name: str, text: str) -> None:
    """Puts ``text`` between the ``name`` markers of the Markdown file ``path``.

    Raises :class:`~pinkp.errors.InputError` when the file lacks the markers (nothing is
    written then).
    """
    path = Path(path)
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    document = path.read_text()
    pattern = re.compile(re.escape(start) + ".*?" + re.escape(end), re.S)
    if not pattern.search(document):
        raise InputError(f"{path} has no {start} ... {end} block")
    path.write_text(pattern.sub(lambda _: f"{start}\n{text}\n{end}", document))
