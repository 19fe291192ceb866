"""What a procedure hands the supervisor: segments that say what to command, and for how long.

A procedure is an iterable (list or generator) of :class:`Segment`. The supervisor pulls one
segment at a time; a generator may receive the :class:`SegmentResult` of the previous segment
through ``send`` (bluesky-style plans), so a Python procedure can loop over measured results.
A segment never touches the rig itself: the supervisor applies limits, arming and the safe
stop around whatever it asks for.

A segment must have the five members of :class:`Segment`. The members of :class:`SegmentDetails`
(log rate, highest frequency, the keys a refusal names, a description and a table) are optional:
every kind of rig.procedure.segments has them, a segment written for one test may lack any of them.
The envelope, the recorder, the supervisor's segment events and the reports read them only through
the functions below (``acquisition_rate_Hz_of(seg)`` ...), which give the default a segment without
the member gets.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from rig.errors import OperatorInterrupt, ProcedureError


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Commands in force when a segment starts (ramps start from here)."""

    force_N: float = 0.0
    position_m: float = 0.0


@runtime_checkable
class Segment(Protocol):
    """The members every segment has (``isinstance(x, Segment)`` checks their presence).

    Read-only: a plain attribute, a class attribute, a frozen dataclass field or a property will do.
    """

    @property
    def name(self) -> str:
        """Shown in the plan, the UI and the log, e.g. "sine 2 Hz"."""
        ...

    @property
    def kind(self) -> str:
        """ramp, hold, sine_disturbance, sine_force, sweep, curve, or a custom segment's own word."""
        ...

    @property
    def duration_s(self) -> float:
        """How long the segment lasts (s), finite and > 0."""
        ...

    @property
    def speed_compensation(self) -> bool | None:
        """Speed compensation on or off during the segment; None: leave it as it is."""
        ...

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        """Force command (N) and driving-actuator position setpoint (m) at times ``t_s``
        since the start of the segment (0 <= t_s <= duration_s)."""
        ...


class SegmentDetails(Segment, Protocol):
    """A segment with every optional member: what rig.procedure.segments' kinds implement.

    Read these through the ``*_of`` functions below, never directly: a custom segment may lack
    any of them. What each defaults to is said beside it.
    """

    @property
    def acquisition_rate_Hz(self) -> float | None:
        """Log sample rate during the segment; divides the control rate. Default None: the control rate."""
        ...

    @property
    def max_frequency_Hz(self) -> float:
        """Highest frequency in the commands, checked against the control rate. Default 0 (none)."""
        ...

    @property
    def envelope_keys(self) -> Mapping[str, str]:
        """Envelope quantity (force, position, velocity, flow, frequency) -> the field a refusal names.
        Default {}: a refusal names the segment."""
        ...

    def describe(self) -> str:
        """The parameters in a few words, for the plan table. Default ''."""
        ...

    def to_table(self) -> Mapping[str, Any]:
        """The segment as a TOML table (kind first), stored in the log's segment events. Default {}."""
        ...


def raised_by_procedure(exc: BaseException) -> bool:
    """Whether an exception out of a procedure's own code is that procedure's failure: anything it
    raises, SystemExit, KeyboardInterrupt and other BaseExceptions included, but not the operator's
    Ctrl-C (OperatorInterrupt, from the ``rig`` command's handler) nor a generator being closed."""
    return not isinstance(exc, OperatorInterrupt | GeneratorExit)


def _frequency_Hz(value: object, member: str, positive: bool) -> float:
    """``value`` if a finite frequency (> 0, or >= 0 unless ``positive``), as given (an int stays an int,
    so messages show it as the file wrote it); ProcedureError naming the member otherwise."""
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        if value > 0 or (value == 0 and not positive):
            return value
    raise ProcedureError(f"{member} = {value!r}: expected a finite number of Hz {'> 0' if positive else '>= 0'}")


def acquisition_rate_Hz_of(seg: Segment) -> float | None:
    """The segment's log sample rate; None (the control rate) when it sets none. Raises ProcedureError
    (naming the member) for anything but None or a finite rate > 0."""
    rate = getattr(seg, "acquisition_rate_Hz", None)
    return None if rate is None else _frequency_Hz(rate, "acquisition_rate_Hz", positive=True)


def max_frequency_Hz_of(seg: Segment) -> float:
    """The highest frequency the segment commands; 0.0 when it does not say (or says None). Raises
    ProcedureError (naming the member) for anything but a finite frequency >= 0."""
    f = getattr(seg, "max_frequency_Hz", None)
    return 0.0 if f is None else _frequency_Hz(f, "max_frequency_Hz", positive=False)


def envelope_keys_of(seg: Segment) -> Mapping[str, str]:
    """Which field a refusal of each envelope quantity names; {} when the segment's kind does not say.
    Read from the class, as the kinds declare it there (a ClassVar)."""
    keys = getattr(type(seg), "envelope_keys", None)
    return keys if isinstance(keys, Mapping) else {}


def description_of(seg: Segment) -> str:
    """The segment's parameters in a few words; '' when it has no ``describe()``."""
    describe = getattr(seg, "describe", None)
    return str(describe()) if callable(describe) else ""


def table_of(seg: Segment) -> dict[str, Any]:
    """The segment's table of parameters; {} when it has no ``to_table()`` or it fails: a custom
    segment's own method, whose parameters are not essential to run or record it."""
    to_table = getattr(seg, "to_table", None)
    if not callable(to_table):
        return {}
    try:
        return dict(to_table())
    except Exception:  # noqa: BLE001 - see above: a failure here must not stop a run
        return {}


def setpoint_parts_of(
    seg: Segment, t_s: np.ndarray, start: Setpoint
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean force, moving force, mean position and moving position at ``t_s``: what a hold keeps
    (the means) and what it tapers out (the moving parts, an oscillation or a sweep). A segment
    without ``setpoint_parts`` has no moving part: a hold slows it to a halt and keeps it there."""
    parts = getattr(seg, "setpoint_parts", None)
    if callable(parts):
        fm, fo, xm, xo = parts(t_s, start)
        return fm, fo, xm, xo
    f, x = seg.setpoints(t_s, start)
    zero = np.zeros_like(np.asarray(t_s, dtype=float))
    return f, zero, x, zero


def own_taper_s_of(seg: Segment) -> float:
    """The segment's own taper of its moving part (s; the longer of its taper in and out), 0 when it
    says none. A hold tapers over at least this long."""
    taper = getattr(seg, "taper_s", None)
    if isinstance(taper, int | float) and not isinstance(taper, bool) and math.isfinite(taper) and taper > 0:
        return float(taper)
    return 0.0


@dataclass(frozen=True, slots=True)
class SegmentResult:
    """What the supervisor reports back to a generator procedure when a segment ends."""

    name: str
    completed: bool
    end_setpoint: Setpoint
    metrics: dict[str, float] = field(default_factory=dict)
