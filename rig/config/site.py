"""The [site] and [meta] tables: where the rig stands and what a report says about a test.

[site] holds the laboratory's time zone (reports show local times in it) and its transducers
with their calibration ([[site.transducer]]); [meta] the test's customer, specimen and project,
which a campaign's [meta] table or ``rig run --meta KEY=VALUE`` overrides for one run. Both are
recorded in every log with the configuration, so a report made later shows them (docs/reports.md).
"""

from __future__ import annotations

import datetime as dt
import re
import zoneinfo
from dataclasses import dataclass

from rig.config.schema import MAX_ITEMS, q
from rig.errors import ConfigError

DATE = re.compile(r"^\d{4}-\d{2}-\d{2}$")


def check_time_zone(name: str, where: str) -> None:
    """Refuse a zone name the IANA database does not know ("" means the machine's local zone)."""
    if not name:
        return
    try:
        zoneinfo.ZoneInfo(name)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError) as exc:
        raise ConfigError(f"{where} = {name!r}: unknown time zone (an IANA name such as Europe/Rome or UTC)") from exc


def _check_date(value: str, where: str) -> None:
    if not value:
        return
    try:
        if not DATE.match(value):
            raise ValueError(value)
        dt.date.fromisoformat(value)
    except ValueError as exc:
        raise ConfigError(f"{where} = {value!r}: expected a date YYYY-MM-DD") from exc


@dataclass(frozen=True)
class Transducer:
    name: str = q("", "Name of the transducer (unique), e.g. 'force cell'")
    channel: str = q("", "Log channel it measures (force, p1, p2, position, velocity, ...)", default="")
    model: str = q("", "Manufacturer and model", default="")
    serial_number: str = q("", "Serial number", default="")
    full_scale: float = q(
        "channel unit", "Full-scale range, in the unit of its channel (0: not stated)", 0.0, 1e12, default=0.0
    )
    uncertainty_pct: float = q(
        "% of full scale", "Calibration uncertainty, percent of full scale (0: not stated)", 0.0, 100.0, default=0.0
    )
    calibration_date: str = q("", "Date of the last calibration, YYYY-MM-DD", default="")
    calibration_due: str = q("", "Date the calibration expires, YYYY-MM-DD", default="")
    certificate: str = q("", "Calibration certificate reference", default="")

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError("site.transducer.name = '': every transducer needs a name")
        _check_date(self.calibration_date, f"site.transducer[{self.name}].calibration_date")
        _check_date(self.calibration_due, f"site.transducer[{self.name}].calibration_due")


@dataclass(frozen=True)
class SiteSettings:
    """Where the rig stands: laboratory, time zone, transducers and their calibration."""

    laboratory: str = q("", "Laboratory or site name shown in reports", default="")
    time_zone: str = q(
        "", "IANA time zone reports show local times in ('' : the machine's local zone when the run starts)", default=""
    )
    transducer: tuple[Transducer, ...] = q(
        "",
        f"Transducers and their calibration ([[site.transducer]] tables, at most {MAX_ITEMS})",
        default=(),
        key="name",
    )

    def __post_init__(self) -> None:
        check_time_zone(self.time_zone, "site.time_zone")
        seen: set[str] = set()
        for t in self.transducer:
            if t.name in seen:
                raise ConfigError(f"site.transducer {t.name!r}: name used twice (names must be unique)")
            seen.add(t.name)


@dataclass(frozen=True)
class TestMetadata:
    """What a report says about the test beyond the rig: who it is for and what was tested."""

    __test__ = False  # not a pytest test class

    customer: str = q("", "Customer the test is made for", default="")
    specimen: str = q("", "Specimen under test (actuator, valve, controller ...)", default="")
    specimen_serial_number: str = q("", "Serial number of the specimen", default="")
    project: str = q("", "Project or order reference", default="")
    description: str = q("", "What the test is for, in a line", default="")


META_KEYS: tuple[str, ...] = tuple(TestMetadata.__dataclass_fields__)
