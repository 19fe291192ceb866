"""Check a procedure against the rig's envelope before anything moves.

The envelope comes from the configuration (rig.config):

- force: |force command| <= actuator.max_force_N (78,000 N, section 4);
- stroke: |position| below the force actuators' end stops (actuator.stroke_total_m / 2), the
  driving actuator's hard stops (driving_actuator.stroke_half_m) and the position transducer's
  range, whichever is least (refused); beyond the nominal travel (actuator.stroke_nominal_m / 2,
  +/-20 mm) only a warning, since section 4 allows for the extra travel;
- velocity: |d position / dt| <= sensors.velocity_max_m_s, or speed compensation would act on
  a clipped signal;
- valve flow: the flow the motion needs, A |v| (A 2 pi f X for a sine), against what the
  servovalve can pass at the load pressure |F| / A at that instant,
  Q_rated sqrt((p_s - p_r - |F| / A) / dp_rated); the same for the driving actuator's valve,
  which pushes against the force actuator;
- frequencies <= control.rate_Hz / 10 (ten control periods per cycle), acquisition rates that
  divide the control rate, durations of at least one control period and at most
  MAX_TEST_DURATION_S per test.

The setpoints are evaluated at the control rate, as the supervisor will command them, so the
peaks are those the rig will be asked for.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.config import RigConfig
from rig.errors import ProcedureError
from rig.procedure import schema
from rig.procedure.loader import Campaign, Procedure
from rig.procedure.plan import M3_S_TO_L_MIN, CampaignPlan, Plan, SegmentPlan
from rig.procedure.protocol import (
    Segment,
    SegmentResult,
    Setpoint,
    acquisition_rate_Hz_of,
    description_of,
    envelope_keys_of,
    max_frequency_Hz_of,
    raised_by_procedure,
)
from rig.procedure.schema import fail

MAX_TEST_DURATION_S = 24 * 3600.0  # a longer test is a mistake in a file, not a plan
SAMPLES_PER_CYCLE_MIN = 10  # highest command frequency = control rate / this
CHUNK = 1 << 17  # setpoints are evaluated this many samples at a time
POSITION_STEP_TOL_M = 1e-9
FORCE_STEP_WARN_N = 1.0


@dataclass(frozen=True, slots=True)
class Envelope:
    """The limits a procedure must stay within, derived from one configuration."""

    max_force_N: float
    position_limit_m: float
    position_limit_reason: str
    nominal_half_travel_m: float
    max_velocity_m_s: float
    control_rate_Hz: float
    max_frequency_Hz: float
    area_m2: float
    pressure_margin_Pa: float  # p_s - p_r
    rated_flow_m3_s: float
    rated_pressure_drop_Pa: float
    drive_area_m2: float
    drive_rated_flow_m3_s: float
    drive_rated_pressure_drop_Pa: float
    max_test_duration_s: float = MAX_TEST_DURATION_S
    # (name, action, quantity, low, high, abs_max) of level limit detectors on force or position
    detectors: tuple[tuple[str, str, str, float, float, float], ...] = ()

    @classmethod
    def from_config(cls, cfg: RigConfig, max_test_duration_s: float = MAX_TEST_DURATION_S) -> Envelope:
        limits = [
            (cfg.actuator.stroke_total_m / 2.0, "force-actuator end stops, actuator.stroke_total_m / 2"),
            (cfg.driving_actuator.stroke_half_m, "driving-actuator hard stops, driving_actuator.stroke_half_m"),
            (cfg.sensors.position_max_m, "position transducer range, sensors.position_max_m"),
        ]
        limit, reason = min(limits, key=lambda x: x[0])
        return cls(
            max_force_N=cfg.actuator.max_force_N,
            position_limit_m=limit,
            position_limit_reason=reason,
            nominal_half_travel_m=cfg.actuator.stroke_nominal_m / 2.0,
            max_velocity_m_s=cfg.sensors.velocity_max_m_s,
            control_rate_Hz=cfg.control.rate_Hz,
            max_frequency_Hz=cfg.control.rate_Hz / SAMPLES_PER_CYCLE_MIN,
            area_m2=cfg.actuator.area_m2,
            pressure_margin_Pa=cfg.hydraulics.supply_pressure_Pa - cfg.hydraulics.return_pressure_Pa,
            rated_flow_m3_s=cfg.servovalve.rated_flow_m3_s,
            rated_pressure_drop_Pa=cfg.servovalve.rated_pressure_drop_Pa,
            drive_area_m2=cfg.driving_actuator.area_m2,
            drive_rated_flow_m3_s=cfg.driving_actuator.valve_rated_flow_m3_s,
            drive_rated_pressure_drop_Pa=cfg.driving_actuator.valve_rated_pressure_drop_Pa,
            max_test_duration_s=max_test_duration_s,
            detectors=_level_detectors(cfg),
        )

    def available_flow_m3_s(self, force_N: np.ndarray) -> np.ndarray:
        """What the force servovalve passes at load pressure |F| / A (full opening)."""
        drop = self.pressure_margin_Pa - np.abs(force_N) / self.area_m2
        return self.rated_flow_m3_s * np.sqrt(np.clip(drop, 0.0, None) / self.rated_pressure_drop_Pa)

    def drive_available_flow_m3_s(self, force_N: np.ndarray) -> np.ndarray:
        """What the driving actuator's valve passes against the force actuator's force."""
        drop = self.pressure_margin_Pa - np.abs(force_N) / self.drive_area_m2
        return self.drive_rated_flow_m3_s * np.sqrt(np.clip(drop, 0.0, None) / self.drive_rated_pressure_drop_Pa)


_DETECTOR_QUANTITY = {
    "force": "force",
    "force_command": "force",
    "position": "position",
    "position_command": "position",
}


def _level_detectors(cfg: RigConfig) -> tuple[tuple[str, str, str, float, float, float], ...]:
    """Limit detectors a procedure's commands could set off (rig.supervisor.limits), to warn about them."""
    from rig.supervisor.limits import limits_config

    out = []
    for d in limits_config(cfg).detector:
        quantity = _DETECTOR_QUANTITY.get(d.channel)
        if d.kind == "level" and quantity and d.action in ("hold", "stop", "trip"):
            out.append((d.name, d.action, quantity, d.low, d.high, d.abs_max))
    return tuple(out)


def _key(seg: Segment, quantity: str) -> str | None:
    key = envelope_keys_of(seg).get(quantity)
    if quantity == "force" and getattr(seg, "mean_N", None) is not None:
        mean = seg.mean_N  # type: ignore[attr-defined]
        amp = getattr(seg, "amplitude_N", 0.0)
        if abs(mean) >= amp:
            key = "mean_N"
    return key


def _culprit(source: str, path: str, seg: Segment, quantity: str, shown: object, reason: str) -> ProcedureError:
    """Refuse naming the key responsible for ``quantity`` in this segment (or the segment)."""
    key = _key(seg, quantity)
    if key is not None and hasattr(seg, key):
        return fail(source, f"{path}.{key}", getattr(seg, key), reason)
    return fail(source, path, shown, reason)


def _check_identity(seg: object, source: str, path: str) -> None:
    """A Python procedure may yield anything: insist on the Segment protocol's attributes."""
    if not isinstance(seg, Segment):
        raise fail(
            source,
            path,
            seg,
            "expected a segment (Ramp, Hold, SineDisturbance, SineForce, Sweep, "
            "Curve or an object with name, kind, duration_s, speed_compensation and setpoints())",
        )
    for attr, types_ in (("name", str), ("kind", str)):
        if not isinstance(getattr(seg, attr), types_):
            raise fail(source, f"{path}.{attr}", getattr(seg, attr), "expected a string")
    if not (seg.speed_compensation is None or isinstance(seg.speed_compensation, bool)):
        raise fail(source, f"{path}.speed_compensation", seg.speed_compensation, "expected true, false or None")
    d = seg.duration_s
    if isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d) or d <= 0:
        raise fail(source, f"{path}.duration_s", d, "allowed > 0 s (a finite number)")
    try:  # the optional members a custom segment may have: their accessors check them
        acquisition_rate_Hz_of(seg)
        max_frequency_Hz_of(seg)
    except ProcedureError as exc:
        raise ProcedureError(f"{source}: {path}.{exc}") from None


def check_segment(
    seg: Segment, start: Setpoint, env: Envelope, source: str, path: str, index: int, start_s: float = 0.0
) -> tuple[SegmentPlan, list[str]]:
    """Check one segment starting from ``start``; its plan row and any warnings."""
    _check_identity(seg, source, path)
    warnings: list[str] = []
    dt = 1.0 / env.control_rate_Hz
    d = float(seg.duration_s)
    if d < dt * (1 - 1e-9):
        raise fail(
            source,
            f"{path}.duration_s",
            seg.duration_s,
            f"allowed >= {dt:g} s (one control period at control.rate_Hz = {env.control_rate_Hz:g})",
        )
    if start_s + d > env.max_test_duration_s:
        raise fail(
            source,
            f"{path}.duration_s",
            seg.duration_s,
            f"the test would last {start_s + d:.0f} s: allowed <= {env.max_test_duration_s:g} s per test",
        )
    rate = acquisition_rate_Hz_of(seg)
    if rate is not None:
        ratio = env.control_rate_Hz / rate
        if rate > env.control_rate_Hz or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise fail(
                source,
                f"{path}.acquisition_rate_Hz",
                rate,
                f"must divide the control rate {env.control_rate_Hz:g} Hz (control.rate_Hz) into a "
                "whole number of periods",
            )
    f_max = max_frequency_Hz_of(seg)
    if f_max > env.max_frequency_Hz * (1 + 1e-12):
        raise _culprit(
            source,
            path,
            seg,
            "frequency",
            f_max,
            f"allowed <= {env.max_frequency_Hz:g} Hz (control.rate_Hz / {SAMPLES_PER_CYCLE_MIN}: "
            f"at least {SAMPLES_PER_CYCLE_MIN} control periods per cycle)",
        )

    ev = _Evaluation()
    for t, force_N, position_m in _chunks(seg, start, d, env.control_rate_Hz, source, path):
        ev.add(t, force_N, position_m, env)
    assert ev.first is not None and ev.last is not None

    if abs(ev.first[1] - start.position_m) > POSITION_STEP_TOL_M:
        raise fail(
            source,
            path,
            seg.name,
            f"position setpoint steps from {start.position_m * 1e3:g} mm to "
            f"{ev.first[1] * 1e3:g} mm at the start: the driving actuator cannot jump",
        )
    if abs(ev.first[0] - start.force_N) > FORCE_STEP_WARN_N:
        warnings.append(
            f"{source}: {path} ({seg.name}): force command steps from {start.force_N:.0f} N to "
            f"{ev.first[0]:.0f} N at the start"
        )
    if abs(ev.peak_force) > env.max_force_N:
        raise _culprit(
            source,
            path,
            seg,
            "force",
            ev.peak_force,
            f"force command reaches {ev.peak_force:.0f} N: allowed |force| <= {env.max_force_N:g} N "
            "(actuator.max_force_N)",
        )
    if abs(ev.peak_position) >= env.position_limit_m:
        raise _culprit(
            source,
            path,
            seg,
            "position",
            ev.peak_position,
            f"position setpoint reaches {ev.peak_position * 1e3:.1f} mm: allowed |position| < "
            f"{env.position_limit_m * 1e3:g} mm ({env.position_limit_reason})",
        )
    if abs(ev.peak_position) > env.nominal_half_travel_m * (1 + 1e-9):
        warnings.append(
            f"{source}: {path} ({seg.name}): position reaches {ev.peak_position * 1e3:.1f} mm, "
            f"beyond the nominal travel ±{env.nominal_half_travel_m * 1e3:g} mm "
            "(actuator.stroke_nominal_m / 2)"
        )
    if ev.peak_velocity > env.max_velocity_m_s:
        raise _culprit(
            source,
            path,
            seg,
            "velocity",
            ev.peak_velocity,
            f"setpoint velocity reaches {ev.peak_velocity:.3f} m/s: allowed <= "
            f"{env.max_velocity_m_s:g} m/s (sensors.velocity_max_m_s, the velocity transducer's range)",
        )
    if ev.flow.ratio > 1.0:
        need, avail, force = ev.flow.worst
        raise _culprit(
            source,
            path,
            seg,
            "flow",
            need,
            f"needs {need * M3_S_TO_L_MIN:.1f} l/min (A |v|) while the force is {force:.0f} N, but "
            f"the servovalve passes {avail * M3_S_TO_L_MIN:.1f} l/min at that load pressure "
            f"(servovalve.rated_flow_m3_s {env.rated_flow_m3_s * M3_S_TO_L_MIN:.0f} l/min at "
            f"{env.rated_pressure_drop_Pa / 1e6:g} MPa drop; "
            f"{(env.pressure_margin_Pa - abs(force) / env.area_m2) / 1e6:.2f} MPa left)",
        )
    if ev.drive.ratio > 1.0:
        need, avail, force = ev.drive.worst
        raise _culprit(
            source,
            path,
            seg,
            "flow",
            need,
            f"the driving actuator needs {need * M3_S_TO_L_MIN:.1f} l/min against {force:.0f} N, but "
            f"its valve passes {avail * M3_S_TO_L_MIN:.1f} l/min there "
            f"(driving_actuator.valve_rated_flow_m3_s)",
        )
    for name, action, quantity, low, high, abs_max in env.detectors:
        lo, hi = (ev.min_force, ev.max_force) if quantity == "force" else (ev.min_position, ev.max_position)
        unit, scale = ("N", 1.0) if quantity == "force" else ("mm", 1e3)
        hit = []
        if max(-lo, hi) > abs_max:
            hit.append(f"|{quantity}| > {abs_max * scale:g} {unit}")
        if hi > high:
            hit.append(f"{quantity} > {high * scale:g} {unit}")
        if lo < low:
            hit.append(f"{quantity} < {low * scale:g} {unit}")
        if hit:
            warnings.append(
                f"{source}: {path} ({seg.name}): the {quantity} command reaches "
                f"{(hi if hi > -lo else lo) * scale:.0f} {unit}; limit detector {name!r} "
                f"({action}) fires at {hit[0]} if the rig follows it"
            )
    need, avail, _ = ev.flow.worst
    dneed, davail, _ = ev.drive.worst
    row = SegmentPlan(
        index=index,
        name=seg.name,
        kind=seg.kind,
        parameters=description_of(seg),
        start_s=start_s,
        duration_s=d,
        speed_compensation=seg.speed_compensation,
        acquisition_rate_Hz=float(rate) if rate is not None else env.control_rate_Hz,
        peak_force_N=ev.peak_force,
        peak_position_m=ev.peak_position,
        peak_velocity_m_s=ev.peak_velocity,
        flow_needed_m3_s=need,
        flow_available_m3_s=avail,
        mean_flow_m3_s=ev.flow_integral / d,
        drive_flow_needed_m3_s=dneed,
        drive_flow_available_m3_s=davail,
        end=Setpoint(float(ev.last[0]), float(ev.last[1])),
    )
    return row, warnings


def _chunks(
    seg: Segment, start: Setpoint, duration_s: float, rate_Hz: float, source: str, path: str
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Setpoints at k / rate for k = 0 .. n, the last sample at exactly ``duration_s``."""
    n = max(1, math.ceil(duration_s * rate_Hz - 1e-9))
    for k0 in range(0, n + 1, CHUNK):
        k = np.arange(k0, min(k0 + CHUNK, n + 1), dtype=float)
        t = np.minimum(k / rate_Hz, duration_s)
        try:
            force, pos = seg.setpoints(t, start)
            force = np.asarray(force, dtype=float)
            pos = np.asarray(pos, dtype=float)
        except ProcedureError:
            raise
        except BaseException as exc:  # noqa: BLE001 - a user segment's bug (even sys.exit()) is a bad procedure
            if not raised_by_procedure(exc):
                raise
            raise fail(source, path, seg.name, f"setpoints() raised {type(exc).__name__}: {exc}") from exc
        if force.shape != t.shape or pos.shape != t.shape:
            raise fail(
                source, path, seg.name, f"setpoints() returned shapes {force.shape}, {pos.shape} for {t.shape} times"
            )
        bad = ~(np.isfinite(force) & np.isfinite(pos))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise fail(source, path, seg.name, f"setpoints are not finite at t = {t[i]:g} s")
        yield t, force, pos


class _Flow:
    """The instant one valve comes closest to its capacity, over a segment."""

    def __init__(self) -> None:
        self.ratio = 0.0  # need / available at the worst instant
        self._worst = (0.0, 0.0, 0.0)  # need, available, force there
        self._at_peak_force = (0.0, math.inf, -1.0)  # need 0, available, |force| (when nothing moves)

    def add(self, need: np.ndarray, avail: np.ndarray, force: np.ndarray) -> None:
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(need > 0, need / avail, 0.0)
        j = int(np.argmax(ratio))
        if ratio[j] > self.ratio:
            self.ratio = float(ratio[j])
            self._worst = (float(need[j]), float(avail[j]), float(force[j]))
        k = int(np.argmax(np.abs(force)))
        if abs(force[k]) > self._at_peak_force[2]:
            self._at_peak_force = (0.0, float(avail[k]), float(abs(force[k])))

    @property
    def worst(self) -> tuple[float, float, float]:
        """(needed, available, force) at the worst instant, or at the peak force if nothing moves."""
        return self._worst if self.ratio > 0 else self._at_peak_force


class _Evaluation:
    """Running peaks over the chunks of one segment."""

    def __init__(self) -> None:
        self.first: tuple[float, float] | None = None
        self.last: tuple[float, float] | None = None
        self._prev: tuple[float, float] | None = None  # (t, x) of the previous sample
        self.peak_force = 0.0
        self.peak_position = 0.0
        self.peak_velocity = 0.0
        self.max_force = self.min_force = 0.0
        self.max_position = self.min_position = 0.0
        self.flow = _Flow()
        self.drive = _Flow()
        self.flow_integral = 0.0  # of A |v| dt

    def add(self, t: np.ndarray, force: np.ndarray, pos: np.ndarray, env: Envelope) -> None:
        if self.first is None:
            self.first = (float(force[0]), float(pos[0]))
            self.max_force = self.min_force = self.first[0]
            self.max_position = self.min_position = self.first[1]
        self.max_force = max(self.max_force, float(force.max()))
        self.min_force = min(self.min_force, float(force.min()))
        self.max_position = max(self.max_position, float(pos.max()))
        self.min_position = min(self.min_position, float(pos.min()))
        self.last = (float(force[-1]), float(pos[-1]))
        i = int(np.argmax(np.abs(force)))
        if abs(force[i]) > abs(self.peak_force):
            self.peak_force = float(force[i])
        i = int(np.argmax(np.abs(pos)))
        if abs(pos[i]) > abs(self.peak_position):
            self.peak_position = float(pos[i])
        # backward differences; the first sample of the segment has no predecessor (speed 0)
        tt = np.concatenate([[self._prev[0]], t]) if self._prev else np.concatenate([[t[0]], t])
        xx = np.concatenate([[self._prev[1]], pos]) if self._prev else np.concatenate([[pos[0]], pos])
        self._prev = (float(t[-1]), float(pos[-1]))
        dt = np.diff(tt)
        speed = np.zeros_like(dt)
        ok = dt > 0
        speed[ok] = np.abs(np.diff(xx)[ok] / dt[ok])
        self.peak_velocity = max(self.peak_velocity, float(speed.max()))
        self.flow_integral += float(np.sum(env.area_m2 * speed * dt))
        self.flow.add(env.area_m2 * speed, env.available_flow_m3_s(force), force)
        self.drive.add(env.drive_area_m2 * speed, env.drive_available_flow_m3_s(force), force)


def check_procedure(proc: Procedure, config: RigConfig, envelope: Envelope | None = None) -> Plan:
    """Check every segment in order, each starting where the previous one ended.

    A Python procedure is dry-run: its generator receives a result with empty metrics after
    each segment. Raises ProcedureError at the first refusal.
    """
    env = envelope if envelope is not None else Envelope.from_config(config)
    source = proc.source
    if proc.acquisition_rate_Hz is not None:
        ratio = env.control_rate_Hz / proc.acquisition_rate_Hz
        if proc.acquisition_rate_Hz > env.control_rate_Hz or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise fail(
                source,
                "procedure.acquisition_rate_Hz",
                proc.acquisition_rate_Hz,
                f"must divide the control rate {env.control_rate_Hz:g} Hz (control.rate_Hz) into a "
                "whole number of periods",
            )
    rows: list[SegmentPlan] = []
    objects: list[Segment] = []
    warnings: list[str] = []
    start = Setpoint(0.0, 0.0)
    t = 0.0
    for i, seg in enumerate(_dry_run(proc, config)):
        row, w = check_segment(seg, start, env, source, f"segment[{i}]", i, t)
        rows.append(row)
        objects.append(seg)
        warnings.extend(w)
        start = row.end
        t += row.duration_s
        if len(rows) > 100_000:
            raise fail(source, "procedure", proc.name, "more than 100000 segments (a generator that never ends?)")
    if abs(start.force_N) > FORCE_STEP_WARN_N or abs(start.position_m) > POSITION_STEP_TOL_M:
        warnings.append(
            f"{source}: ends at {start.force_N:.0f} N, {start.position_m * 1e3:g} mm: the safe stop "
            "ramps the force to zero"
        )
    return Plan(
        procedure=proc,
        segments=tuple(rows),
        warnings=tuple(warnings),
        dry_run=proc.is_python,
        segment_objects=tuple(objects),
    )


def _dry_run(proc: Procedure, config: RigConfig) -> Iterator[Segment]:
    """Iterate a procedure as the supervisor would, building each segment inside its location.

    Segments a Python generator builds are validated with the procedure file and
    ``segment[i]`` as their location.
    """
    gen = proc.open(config)
    i = 0
    result: SegmentResult | None = None
    start = Setpoint(0.0, 0.0)
    while True:
        seg = _pull(gen, result, proc, i)
        if seg is _END:
            return
        yield seg
        # the caller checked it; hand the generator what the supervisor would (no measurements)
        end = _end_setpoint(seg, start, proc.source, f"segment[{i}]")
        result = SegmentResult(name=getattr(seg, "name", ""), completed=True, end_setpoint=end, metrics={})
        start = end
        i += 1


_END = object()


def _pull(
    gen: Generator[Segment, SegmentResult | None, None], result: SegmentResult | None, proc: Procedure, i: int
) -> Any:
    """The procedure's next segment (``_END`` when it is done), its errors located at segment[i]. A bug in
    a Python procedure is a bad procedure: it stops a check with a clear error, and a run safely."""
    try:
        with schema.location(proc.source, f"segment[{i}]"):
            return next(gen) if result is None else gen.send(result)
    except StopIteration:
        return _END
    except ProcedureError:
        raise
    except BaseException as exc:  # noqa: BLE001 - sys.exit() or KeyboardInterrupt in it too
        if not raised_by_procedure(exc):
            raise
        from rig.procedure.loader import _python_error

        raise _python_error(proc.source, proc.text, exc, "the procedure raised") from exc


def _end_setpoint(seg: Segment, start: Setpoint, source: str = "", path: str = "") -> Setpoint:
    """Where the segment ends (the next one starts there); a segment whose setpoints() fails on this
    one-sample call, or answers it with no finite sample, is a bad procedure."""
    name = getattr(seg, "name", "")
    try:
        force, pos = seg.setpoints(np.array([float(seg.duration_s)]), start)
        end = Setpoint(
            float(np.ravel(np.asarray(force, dtype=float))[0]), float(np.ravel(np.asarray(pos, dtype=float))[0])
        )
    except BaseException as exc:  # noqa: BLE001 - a user segment's bug is a bad procedure
        if not raised_by_procedure(exc):
            raise
        raise fail(
            source, path, name, f"setpoints() raised {type(exc).__name__}: {exc} for one sample at t = duration_s"
        ) from exc
    if not (math.isfinite(end.force_N) and math.isfinite(end.position_m)):
        raise fail(source, path, name, "setpoints() is not finite at t = duration_s")
    return end


def check(target: Procedure | Campaign, config: RigConfig, envelope: Envelope | None = None) -> Plan | CampaignPlan:
    """Check a procedure or every test of a campaign."""
    env = envelope if envelope is not None else Envelope.from_config(config)
    if isinstance(target, Procedure):
        return check_procedure(target, config, env)
    plans = []
    for test in target.tests:
        try:
            plans.append((test, check_procedure(test.procedure, config, env)))
        except ProcedureError as exc:
            if test.procedure.source == target.source:
                raise
            raise ProcedureError(f"{exc} (test {test.name!r}, {test.key_path} of {target.source})") from exc
    return CampaignPlan(campaign=target, tests=tuple(plans))


def guarded(
    proc: Procedure,
    config: RigConfig,
    plan: Plan,
    envelope: Envelope | None = None,
    yielded: list[Segment] | None = None,
) -> Generator[Segment, SegmentResult | None, None]:
    """The procedure's segments for the supervisor, each checked before it starts.

    A segment that differs from the one ``rig check`` saw at that place (a Python procedure
    branching on measurements) is checked against the envelope from the setpoint the last
    segment ended at; a refusal, or an exception in the procedure's own code, raises
    ProcedureError, on which the supervisor stops safely. ``yielded`` collects the segments
    in the order they were handed over.
    """
    env = envelope if envelope is not None else Envelope.from_config(config)
    seen = plan.segment_objects
    gen = proc.open(config)
    result: SegmentResult | None = None
    start = Setpoint(0.0, 0.0)
    t = 0.0
    i = 0
    while True:
        seg = _pull(gen, result, proc, i)
        if seg is _END:
            return
        if not (i < len(seen) and _same(seg, seen[i])):
            check_segment(seg, start, env, proc.source, f"segment[{i}]", i, t)
        if yielded is not None:
            yielded.append(seg)
        result = yield seg
        start = result.end_setpoint if result is not None else _end_setpoint(seg, start, proc.source, f"segment[{i}]")
        t += float(seg.duration_s)
        i += 1


def _same(a: object, b: object) -> bool:
    from dataclasses import is_dataclass

    if type(a) is not type(b) or not is_dataclass(a):
        return a is b
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - fields that do not compare (arrays): treat as different
        return False
