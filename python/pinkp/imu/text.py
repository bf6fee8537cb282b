"""Delimited text tables (CSV, tab-separated) as the IMU readers need them: columns by name, the
file line of every row (for error messages), empty cells as NaN.

Hand-written rather than ``polars.read_csv`` or ``numpy.genfromtxt`` because the exports put
free-form header lines before the table (``sep=,``, ``// Update Rate: ...``), leave whole time
columns empty, and the errors must name the file line and column of a bad cell, which neither
keeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pinkp.errors import RecordingError

#: Delimiters tried, in order, when a header line does not say which one it uses.
DELIMITERS = ("\t", ",", ";")


def read_lines(path: str | Path) -> list[str]:
    """The lines of a text file (any line ending), UTF-8 (with or without a byte-order mark)
    or, failing that, Latin-1 (older Windows exports write ``©`` that way)."""
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise RecordingError(f"{source}: cannot read the file ({exc.strerror or exc})") from exc
    if b"\x00" in raw[:4096]:
        raise RecordingError(f"{source}: not a text file (it holds NUL bytes)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.splitlines()


def guess_delimiter(header: str) -> str:
    """The delimiter of a header line: the first of :data:`DELIMITERS` it holds."""
    for delimiter in DELIMITERS:
        if delimiter in header:
            return delimiter
    return ","


@dataclass(frozen=True, eq=False)
class Table:
    """The rows of a delimited table below its header line, as text."""

    source: str
    header: tuple[str, ...]
    rows: list[list[str]]
    lines: np.ndarray
    """``(T,)`` the 1-based file line of each row."""
    truncated_line: int | None = None
    """The file's last line when it was cut short (fewer cells than the header) and dropped."""

    def __len__(self) -> int:
        return len(self.rows)

    def has(self, name: str) -> bool:
        """Whether the header has the column ``name``."""
        return name in self.header

    def is_empty(self, name: str) -> bool:
        """Whether every cell of column ``name`` is empty (MT Manager leaves unused time columns
        that way)."""
        i = self.header.index(name)
        return all(not row[i] for row in self.rows)

    def text(self, name: str) -> list[str]:
        """The cells of column ``name``, stripped."""
        i = self.header.index(name)
        return [row[i] for row in self.rows]

    def numbers(self, name: str) -> np.ndarray:
        """Column ``name`` as float64, empty cells as NaN; a cell that is not a number raises
        :class:`~pinkp.errors.RecordingError` naming its line and column."""
        cells = self.text(name)
        out = np.empty(len(cells))
        for k, cell in enumerate(cells):
            try:
                out[k] = float(cell) if cell else np.nan
            except ValueError:
                raise RecordingError(
                    f"{self.source}: line {int(self.lines[k])}, column {name!r}: "
                    f"{cell[:40]!r} is not a number"
                ) from None
        return out


def parse_table(
    source: str,
    lines: list[str],
    header_index: int,
    delimiter: str | None = None,
    comment: str | None = None,
) -> Table:
    """The table whose header is ``lines[header_index]``: every later non-blank line (lines
    starting with ``comment`` skipped) is a row. A row with more cells than the header is
    refused unless the extra cells are empty; a shorter row is dropped (and reported in
    :attr:`Table.truncated_line`) when it is the file's last line (a recording cut while
    writing), else refused."""
    header_line = lines[header_index]
    delimiter = delimiter or guess_delimiter(header_line)
    header = tuple(cell.strip() for cell in header_line.split(delimiter))
    while header and not header[-1]:
        header = header[:-1]
    seen: set[str] = set()
    for name in header:
        if not name:
            raise RecordingError(f"{source}: line {header_index + 1}: the header has an empty name")
        if name in seen:
            raise RecordingError(
                f"{source}: line {header_index + 1}: the header names {name!r} twice"
            )
        seen.add(name)
    width = len(header)
    rows: list[list[str]] = []
    numbers: list[int] = []
    truncated = None
    last = max((i for i, line in enumerate(lines) if line.strip()), default=header_index)
    for i in range(header_index + 1, len(lines)):
        line = lines[i]
        if not line.strip() or (comment and line.lstrip().startswith(comment)):
            continue
        cells = [cell.strip() for cell in line.split(delimiter)]
        if len(cells) > width:
            if any(cells[width:]):
                raise RecordingError(
                    f"{source}: line {i + 1} has {len(cells)} cells, the header {width}"
                )
            cells = cells[:width]
        elif len(cells) < width:
            if i != last:
                raise RecordingError(
                    f"{source}: line {i + 1} has {len(cells)} cells, the header {width}"
                )
            truncated = i + 1
            continue
        rows.append(cells)
        numbers.append(i + 1)
    return Table(
        source=source,
        header=header,
        rows=rows,
        lines=np.asarray(numbers, dtype=np.int64),
        truncated_line=truncated,
    )
