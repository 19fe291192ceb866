"""A log's commands through the twin: what the twin's force, pressures and velocity would have been.

The replay starts the twin at rest, depressurised (as every run starts), and feeds it the log's own
commands row by row: the supervisor's state (which says whether the outputs were enabled and the
force loop closed), the solenoid, the force command after the supervisor's ramps, the driving
actuator's position setpoint and the speed compensation. The twin's force law runs where the log's
did, on the twin's own measurements, so its valve command is the twin's, to compare with the log's.
A log decimated below the control rate is replayed on the control rate's grid (commands held or
interpolated between rows) and the twin is read at the log's rows.

    traces = replay("out/runs/fig12-0N-2Hz.h5")     # the log's own configuration
    traces.force_N, traces.p1_Pa, traces.velocity_m_s  # on traces.t_s, the log's time
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.config import RigConfig, parse_config
from rig.config.limits import STATE_LABELS
from rig.errors import ConfigError, LogError
from rig.logs.reader import open_log
from sim_backend.twin.batch import Recording, TwinBatch

COMMAND_CHANNELS = ("time", "state", "solenoid", "force_command", "position_command", "speed_compensation")
MEASURED_CHANNELS = ("p1", "p2", "velocity", "force", "valve_command", "position", "dp", "supply_pressure")
_AT_REST = (STATE_LABELS.index("off"), STATE_LABELS.index("ready"), STATE_LABELS.index("arming"))


@dataclass(frozen=True)
class LogCommands:
    """A log's commands on the control grid, and its measured channels at its own rows."""

    path: Path
    rate_Hz: float
    config: RigConfig
    t_s: np.ndarray  # the log's row times
    rows: np.ndarray  # control cycle of each log row
    state: np.ndarray  # per control cycle
    solenoid: np.ndarray
    force_command_N: np.ndarray
    position_command_m: np.ndarray
    compensation: np.ndarray
    measured: dict[str, np.ndarray]  # at the log's rows

    @property
    def cycles(self) -> int:
        return int(self.state.shape[0])


@dataclass(frozen=True)
class ReplayTraces:
    """The twin's answer to a log's commands, at the log's row times (SI units)."""

    t_s: np.ndarray
    force_N: np.ndarray
    p1_Pa: np.ndarray
    p2_Pa: np.ndarray
    dp_Pa: np.ndarray
    velocity_m_s: np.ndarray
    position_m: np.ndarray
    valve_command: np.ndarray
    supply_pressure_Pa: np.ndarray
    trip_causes: tuple[str, ...] = ()


def log_config(path: str | Path) -> RigConfig:
    """The configuration a log was run with (its stored text)."""
    with open_log(path) as log:
        text = log.run_info.config_text
    if not text:
        raise ConfigError(f"{path}: the log holds no configuration: give one (--config)")
    return parse_config(text, source=f"{path} (the configuration it stores)")


def read_commands(path: str | Path, config: RigConfig | None = None) -> LogCommands:
    """The commands and measurements of a log, checked for a replay."""
    p = Path(path)
    with open_log(p) as log:
        names = [c.name for c in log.channel_info]
        missing = [c for c in COMMAND_CHANNELS + MEASURED_CHANNELS if c not in names]
        if missing:
            raise LogError(f"{p}: no channel(s) {', '.join(missing)}: the replay needs the supervisor's rows")
        frame = log.frame(list(COMMAND_CHANNELS + MEASURED_CHANNELS), segments=())
        rate = log.rate_Hz
        text = log.run_info.config_text
    if frame.shape[0] < 2:
        raise LogError(f"{p}: {frame.shape[0]} rows: nothing to replay")
    cfg = (
        config
        if config is not None
        else (parse_config(text, source=f"{p} (the configuration it stores)") if text else None)
    )
    if cfg is None:
        raise ConfigError(f"{p}: the log holds no configuration: give one (--config)")
    if abs(cfg.control.rate_Hz - rate) > 1e-9 * rate:
        raise ConfigError(
            f"{p}: logged at {rate:g} Hz but control.rate_Hz = {cfg.control.rate_Hz:g} Hz in the configuration"
        )
    t = frame["time"].to_numpy(dtype=float)
    dt = 1.0 / rate
    k = np.rint((t - t[0]) / dt).astype(np.int64)
    if np.any(np.diff(k) <= 0) or np.max(np.abs((t - t[0]) / dt - k)) > 0.25:
        raise LogError(f"{p}: row times are not on the {rate:g} Hz grid of the control cycles: cannot be replayed")
    if int(frame["state"].iloc[0]) not in _AT_REST:
        label = (
            STATE_LABELS[int(frame["state"].iloc[0])] if 0 <= int(frame["state"].iloc[0]) < len(STATE_LABELS) else "?"
        )
        raise LogError(
            f"{p}: the log starts in state {label!r}: the replay starts the twin at rest, depressurised, "
            "so it needs the log from before arming"
        )
    n = int(k[-1]) + 1
    grid = np.arange(n)
    held = np.searchsorted(k, grid, side="right") - 1  # the last log row at or before each cycle

    def hold(name: str) -> np.ndarray:
        return frame[name].to_numpy(dtype=float)[held]

    def interp(name: str) -> np.ndarray:
        return np.interp(grid, k, frame[name].to_numpy(dtype=float))

    measured = {name: frame[name].to_numpy(dtype=float) for name in MEASURED_CHANNELS}
    return LogCommands(
        p,
        rate,
        cfg,
        t,
        k,
        hold("state"),
        hold("solenoid"),
        interp("force_command"),
        interp("position_command"),
        hold("speed_compensation"),
        measured,
    )


def replay_cases(
    cmds: LogCommands,
    configs: Sequence[RigConfig],
    *,
    noise: bool = False,
    seeds: Sequence[int] | None = None,
    ideal_converters: bool = False,
    channels: Sequence[str] = MEASURED_CHANNELS,
) -> tuple[np.ndarray, list[list[str]]]:
    """Replay the log once per configuration; returns (cases, log rows, channels) and each case's trips.
    A case that goes non-finite stops there (NaN rows after it); no other trip applies in a replay."""
    batch = TwinBatch(configs, seeds, noise=noise, ideal_converters=ideal_converters, trips=False)
    rec = batch.replay(
        cmds.state,
        cmds.solenoid,
        cmds.force_command_N,
        cmds.position_command_m,
        cmds.compensation,
        record=Recording(tuple(channels)),
    )
    assert rec is not None
    return rec[:, cmds.rows, :], [batch.trip_causes(c) for c in range(batch.n)]


def replay(
    log_path: str | Path, config: RigConfig | None = None, *, noise: bool = False, seed: int | None = None
) -> ReplayTraces:
    """The twin's force, pressures, velocity, position and valve command over the log's time, from the
    log's commands (``config``: the twin's configuration, default the log's own; ``noise``: with the
    transducers' noise, seeded by ``seed`` or the configuration's)."""
    cmds = read_commands(log_path, config)
    cfg = cmds.config
    rec, trips = replay_cases(cmds, [cfg], noise=noise, seeds=[cfg.simulation.seed if seed is None else seed])
    r = {name: rec[0, :, i] for i, name in enumerate(MEASURED_CHANNELS)}
    return ReplayTraces(
        t_s=cmds.t_s,
        force_N=r["force"],
        p1_Pa=r["p1"],
        p2_Pa=r["p2"],
        dp_Pa=r["dp"],
        velocity_m_s=r["velocity"],
        position_m=r["position"],
        valve_command=r["valve_command"],
        supply_pressure_Pa=r["supply_pressure"],
        trip_causes=tuple(trips[0]),
    )


def rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan
