"""Which sensor is on which link: a sensor map (a dict or a small TOML file).

A key names a sensor by its device id (``00B421EF``), its file stem
(``Pelvis_20210820_202113_836``), its Xsens DOT device tag, or a prefix of its file name ended by
``_``, ``-``, ``.`` or a space (``Pelvis`` for ``Pelvis_20210820_202113_836.csv``); the value is
a link name. An exact name wins over a prefix, a longer prefix over a shorter one. The TOML
form is a ``[sensors]`` table::

    [sensors]
    Pelvis = "Pelvis"
    LTibia = "LeftLowerLeg"
    "00B421EF" = "RightForeArm"

A sensor mapped to a link that a recording does not ask for is left out of it; a sensor the map
does not name is an error (so no file is dropped by a typo).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from pinkp.config import read_toml
from pinkp.errors import InputError, RecordingError
from pinkp.imu.samples import SensorSamples

#: Characters that may end a file-name prefix key.
PREFIX_ENDS = "_-. "


@dataclass(frozen=True, eq=False)
class SensorMap(Mapping[str, str]):
    """Sensor names (device ids, file stems, device tags or file-name prefixes) -> link names;
    a read-only mapping (``sensor_map["Pelvis"]``, ``sensor_map.values()``, ``== dict``)."""

    entries: Mapping[str, str]
    source: str | None = None
    """The file it was read from, for messages."""

    def __post_init__(self) -> None:
        if not isinstance(self.entries, Mapping):
            raise InputError(
                f"a sensor map must be a mapping of names to links, got {self.entries!r}"
            )
        for key, link in self.entries.items():
            if not isinstance(key, str) or not key or not isinstance(link, str) or not link:
                where = f"{self.source}: " if self.source else ""
                raise InputError(
                    f"{where}sensor map entry {key!r} = {link!r}: keys and links must be "
                    "non-empty strings"
                )
        # a copy, so later edits of the caller's dict do not change the map
        object.__setattr__(self, "entries", dict(self.entries))

    def __getitem__(self, key: str) -> str:
        return self.entries[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.entries)

    def __len__(self) -> int:
        return len(self.entries)

    def __repr__(self) -> str:
        origin = f", source={self.source!r}" if self.source else ""
        return f"SensorMap({dict(self.entries)!r}{origin})"

    @classmethod
    def of(cls, value: SensorMap | Mapping[str, str]) -> SensorMap:
        """``value`` as a :class:`SensorMap` (a dict is wrapped)."""
        return value if isinstance(value, SensorMap) else cls(dict(value))

    @classmethod
    def identity(cls, links: Iterable[str]) -> SensorMap:
        """Every link name mapped to itself: sensors named (or whose files are prefixed) by
        their link."""
        return cls({link: link for link in links})

    def match(self, samples: SensorSamples) -> tuple[str, str] | None:
        """``(key, link)`` for a sensor, or None when no key names it; raises
        :class:`~pinkp.errors.RecordingError` when keys of different links name it."""
        names = _names(samples)
        exact = [k for k in self.entries if k in names]
        if not exact:
            file_name = Path(samples.source).name
            exact = [
                k
                for k in self.entries
                if len(file_name) > len(k)
                and file_name.startswith(k)
                and file_name[len(k)] in PREFIX_ENDS
            ]
            if exact:
                longest = max(len(k) for k in exact)
                exact = [k for k in exact if len(k) == longest]
        if not exact:
            return None
        links = {self.entries[k] for k in exact}
        if len(links) > 1:
            pairs = ", ".join(f"{k!r} -> {self.entries[k]!r}" for k in exact)
            raise RecordingError(
                f"{samples.source}: sensor {samples.sensor!r} is named by several keys of the "
                f"sensor map{self._from()}, with different links: {pairs}"
            )
        return exact[0], self.entries[exact[0]]

    def _from(self) -> str:
        return f" ({self.source})" if self.source else ""


def _names(samples: SensorSamples) -> set[str]:
    names = {samples.sensor, Path(samples.source).stem}
    for key in ("device_id", "device_tag", "id"):
        value = samples.report.get(key)
        if value:
            names.add(str(value))
    return names


def read_sensor_map(path: str | Path) -> SensorMap:
    """A :class:`SensorMap` from a TOML file with a ``[sensors]`` table of ``name = "Link"``
    (module docstring); a file of top-level ``name = "Link"`` pairs is read too. Raises
    :class:`~pinkp.errors.InputError` naming the file and the bad entry."""
    source = str(path)
    data = read_toml(path, "sensor map")
    table = data.get("sensors", data)
    if not isinstance(table, dict) or not table:
        raise InputError(f'{source}: a sensor map needs a [sensors] table of name = "Link"')
    for key, value in table.items():
        if not isinstance(value, str):
            raise InputError(
                f"{source}: sensor map entry {key!r} must be a link name (a string), got {value!r}"
            )
    return SensorMap(table, source=source)
