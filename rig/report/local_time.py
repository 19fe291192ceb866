"""Times as the site reads them: a log's UTC instants in the site's time zone, with the zone named.

The zone is the one the log recorded (the configuration's [site] time_zone, else the zone of the
machine that ran the test, rig.logs.provenance.local_time_zone); a log older than those records
is shown in UTC, and ``rig report --time-zone`` overrides every log's zone.
"""

from __future__ import annotations

import datetime as dt
import re
import zoneinfo
from collections.abc import Mapping
from typing import Any

OFFSET = re.compile(r"^UTC([+-])(\d{2}):(\d{2})$")


def zone(name: str) -> dt.tzinfo:
    """An IANA zone or a fixed "UTC+01:00" offset; UTC for a name neither reads."""
    m = OFFSET.match(name or "")
    if m:
        sign = 1 if m.group(1) == "+" else -1
        return dt.timezone(sign * dt.timedelta(hours=int(m.group(2)), minutes=int(m.group(3))), name)
    try:
        return zoneinfo.ZoneInfo(name) if name else dt.UTC
    except (zoneinfo.ZoneInfoNotFoundError, ValueError):
        return dt.UTC


def log_zone(metadata: Mapping[str, Any], config_parsed: Mapping[str, Any]) -> tuple[str, str]:
    """(zone name, where it came from) for one log."""
    site = config_parsed.get("site") if isinstance(config_parsed.get("site"), dict) else {}
    configured = site.get("time_zone") if isinstance(site, dict) else None
    if isinstance(configured, str) and configured:
        return configured, "site.time_zone"
    host = metadata.get("host_time_zone")
    if isinstance(host, str) and host:
        return host, "the zone of the machine that ran it"
    return "UTC", "no zone recorded (older log): UTC"


def local(iso_utc: Any, zone_name: str) -> str | None:
    """``2026-12-15 12:44:28 CET (Europe/Rome)`` for an ISO UTC instant; None when there is none."""
    if not isinstance(iso_utc, str) or not iso_utc:
        return None
    try:
        t = dt.datetime.fromisoformat(iso_utc)
    except ValueError:
        return iso_utc
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    lt = t.astimezone(zone(zone_name))
    abbrev = lt.tzname() or ""
    suffix = f"{abbrev} ({zone_name})" if abbrev and abbrev != zone_name else zone_name
    return f"{lt:%Y-%m-%d %H:%M:%S} {suffix}"
