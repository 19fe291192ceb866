"""Closed-loop experiments on the digital twin: the force law and the simulated rig in lockstep.

This is the loop of a test without the supervisor's lifecycle and limits around it, for design
and for checking the twin against the paper (section 6): setpoint schedules are numpy arrays, the
loop is read -> law -> write at the control rate, and the result is a :class:`Trace` of arrays.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from rig.backend import Command
from rig.config import RigConfig
from rig.control.law import AdaptiveForceLaw


@dataclass(frozen=True)
class Trace:
    """Time histories of one run (SI units)."""

    t_s: np.ndarray
    force_command_N: np.ndarray
    force_N: np.ndarray  # measured: A (p1 - p2) from the transducers
    dp_Pa: np.ndarray  # measured p1 - p2
    position_command_m: np.ndarray
    position_m: np.ndarray  # measured driving actuator position
    velocity_m_s: np.ndarray  # measured relative velocity
    valve_command: np.ndarray
    V_S: np.ndarray
    flow_m3_s: np.ndarray  # true servovalve load flow
    true_force_N: np.ndarray
    wall_s: float  # wall-clock time the run took

    @property
    def realtime_factor(self) -> float:
        return float(self.t_s[-1] + (self.t_s[1] - self.t_s[0])) / self.wall_s


def run_closed_loop(
    cfg: RigConfig,
    force_N: np.ndarray,
    position_m: np.ndarray,
    compensation: np.ndarray | bool,
    seed: int | None = None,
    substep_factor: int = 1,
) -> Trace:
    """Arm at t = 0 and follow the schedules (one value per control period)."""
    from sim_backend.backend import SimBackend

    n = len(force_N)
    comp = np.broadcast_to(np.asarray(compensation, dtype=bool), (n,))
    backend = SimBackend(cfg, seed=seed, substep_factor=substep_factor)
    backend.open()
    backend.arm()
    law = AdaptiveForceLaw.from_config(cfg)
    period = 1.0 / cfg.control.rate_Hz
    rec = np.empty((n, 10))
    rig = backend.rig
    wall0 = time.perf_counter()
    for k in range(n):
        s = backend.read()
        out = law.step_array(float(force_N[k]), s.p1_Pa, s.p2_Pa, s.velocity_m_s, bool(comp[k]))
        rec[k, 0] = out[1]
        rec[k, 1] = s.p1_Pa - s.p2_Pa
        rec[k, 2] = s.position_m
        rec[k, 3] = s.velocity_m_s
        rec[k, 4] = out[0]
        rec[k, 5] = out[6]
        backend.write(Command(k, float(out[0]), True, float(position_m[k])))
        tr = rig.truth_row()
        rec[k, 6] = tr[10]
        rec[k, 7] = tr[2]
    wall = time.perf_counter() - wall0
    t = np.arange(n) * period
    return Trace(
        t,
        np.asarray(force_N, float),
        rec[:, 0],
        rec[:, 1],
        np.asarray(position_m, float),
        rec[:, 2],
        rec[:, 3],
        rec[:, 4],
        rec[:, 5],
        rec[:, 6],
        rec[:, 7],
        wall,
    )


def raised_cosine(x: np.ndarray) -> np.ndarray:
    """0 -> 1 smoothly over x in [0, 1]."""
    xc = np.clip(x, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(math.pi * xc)


@dataclass(frozen=True)
class SineCase:
    """Section 6, Figures 11-14: a steady force command and a sinusoidal bogie disturbance."""

    force_N: float
    amplitude_m: float
    frequency_Hz: float
    compensation: bool
    cycles: int = 4
    arm_s: float = 1.5
    ramp_s: float = 0.5
    settle_s: float = 1.0
    taper_cycles: float = 1.0

    @property
    def disturbance_start_s(self) -> float:
        return self.arm_s + self.ramp_s + self.settle_s

    @property
    def analysis_start_s(self) -> float:
        """After the taper in and one more cycle of settling."""
        return self.disturbance_start_s + (self.taper_cycles + 1.0) / self.frequency_Hz

    def schedule(self, rate_Hz: float) -> tuple[np.ndarray, np.ndarray]:
        total = self.disturbance_start_s + (self.taper_cycles + 1.0 + self.cycles) / self.frequency_Hz
        t = np.arange(int(round(total * rate_Hz))) / rate_Hz
        force = self.force_N * raised_cosine((t - self.arm_s) / self.ramp_s)
        td = t - self.disturbance_start_s
        env = raised_cosine(td * self.frequency_Hz / self.taper_cycles)
        pos = np.where(td > 0, self.amplitude_m * env * np.sin(2 * math.pi * self.frequency_Hz * td), 0.0)
        return force, pos


@dataclass(frozen=True)
class RampCase:
    """Figure 8: force command 0 -> final over ramp_s, no disturbance."""

    final_N: float = 55000.0
    ramp_s: float = 1.63
    arm_s: float = 1.5
    hold_s: float = 1.5
    compensation: bool = True

    def schedule(self, rate_Hz: float) -> tuple[np.ndarray, np.ndarray]:
        t = np.arange(int(round((self.arm_s + self.ramp_s + self.hold_s) * rate_Hz))) / rate_Hz
        force = self.final_N * np.clip((t - self.arm_s) / self.ramp_s, 0.0, 1.0)
        return force, np.zeros_like(t)


@dataclass(frozen=True)
class SteppedSineCase:
    """Figure 9: force command +/- amplitude about a mean, dwelling at each frequency."""

    amplitude_N: float = 5000.0
    mean_N: float = 0.0
    frequencies_Hz: tuple[float, ...] = (1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 12.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 70.0)
    min_dwell_s: float = 0.6
    dwell_cycles: int = 8
    skip_cycles: int = 3
    arm_s: float = 1.5
    compensation: bool = True

    def windows(self) -> list[tuple[float, float, float]]:
        out, t0 = [], self.arm_s + 0.5
        for f in self.frequencies_Hz:
            d = max(self.min_dwell_s, self.dwell_cycles / f)
            d = math.ceil(d * f) / f
            out.append((t0, t0 + d, f))
            t0 += d
        return out

    def schedule(self, rate_Hz: float) -> tuple[np.ndarray, np.ndarray]:
        win = self.windows()
        t = np.arange(int(round((win[-1][1] + 0.1) * rate_Hz))) / rate_Hz
        force = np.full_like(t, self.mean_N) * raised_cosine((t - self.arm_s) / 0.5)
        for t0, t1, f in win:
            m = (t >= t0) & (t < t1)
            force[m] = self.mean_N + self.amplitude_N * np.sin(2 * math.pi * f * (t[m] - t0))
        return force, np.zeros_like(t)


def run_case(
    cfg: RigConfig, case: SineCase | RampCase | SteppedSineCase, seed: int | None = None, substep_factor: int = 1
) -> Trace:
    force, pos = case.schedule(cfg.control.rate_Hz)
    return run_closed_loop(cfg, force, pos, case.compensation, seed=seed, substep_factor=substep_factor)
