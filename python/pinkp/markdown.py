"""Tables of results written into the README and docs/ by the commands that measured them.

:func:`write_block` replaces the text between ``<!-- NAME:start -->`` and ``<!-- NAME:end -->``
in a Markdown file, so a table is regenerated, never copied by hand (``python -m pinkp.evaluate
--markdown``, ``benchmarks/real_motion.py --markdown``); :func:`publish` is the print /
``--json`` / ``--markdown`` ending every benchmark script shares."""

from __future__ import annotations

import json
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


def publish(
    text: str, data, name: str, json_path: str | Path | None, markdown: str | Path | None
) -> None:
    """What a benchmark script does with its result: prints ``text``, writes ``data`` as JSON
    to ``json_path`` and ``text`` into the ``name`` block of ``markdown`` (each when given)."""
    print(text)
    if json_path:
        Path(json_path).write_text(json.dumps(data, indent=1) + "\n")
    if markdown:
        write_block(markdown, name, text)
