"""The digital twin's plant linearised at an operating point, with the servovalve open to either side.

The plant is linearised numerically about an armed operating point of the twin itself (the same
``derivatives`` the simulator integrates, so Figure 3's blocks — servovalve dynamics, flow and
pressure gains, line capacitance, bypass leakage, piston mass, transducer filters — all appear with
the twin's values), with the driving actuator's position loop closed inside it; its responses per
valve command include the 1 kHz sampling's zero-order hold and the I/O delay. At a loaded point
the valve's flow gain is sqrt(p_s - p_L) metering into the loaded line and sqrt(p_s + p_L) letting
it out, so each operating force is linearised on both sides (PlantPoint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.config import RigConfig
from rig.control.law import AdaptiveForceLaw


def operating_point(cfg: RigConfig, force_N: float = 0.0, settle_s: float = 3.0) -> np.ndarray:
    """The plant's state after holding ``force_N`` armed for ``settle_s`` (rig mode, no disturbance).

    The plant (rig.plant) integrated as the twin integrates it, with the law closed on the transducer
    states and the driving actuator's position loop holding zero; no noise and no converters, which
    an operating point does not need."""
    from rig.control.position import PositionController, PositionParams
    from rig.plant.params import plant_params
    from rig.plant.physics import (
        S_SP1,
        S_SP2,
        S_SPOS,
        S_SVEL,
        U_DRIVE_VALVE,
        U_VALVE,
        advance_period,
        healthy_inputs,
        initial_state,
    )

    p = plant_params(cfg)
    x = initial_state(p)
    u = healthy_inputs(0.0, solenoid=True)
    u_old = u.copy()
    work = np.empty((5, x.shape[0]))
    period = 1.0 / cfg.control.rate_Hz
    delay = min(cfg.simulation.command_delay_s, 0.999 * period)
    law = AdaptiveForceLaw.from_config(cfg)
    position = PositionController(PositionParams.from_config(cfg))
    n = int(settle_s * cfg.control.rate_Hz)
    for k in range(n):
        fc = force_N * min(1.0, k / (0.5 * n))
        out = law.step_array(fc, x[S_SP1], x[S_SP2], x[S_SVEL], False)
        u_old[:] = u
        u[U_VALVE] = max(-1.0, min(1.0, float(out[0])))
        u[U_DRIVE_VALVE] = position.step(0.0, x[S_SPOS])
        advance_period(x, u_old, u, p, period, delay, cfg.simulation.substeps, cfg.simulation.stability_margin, work)
    return x.copy()


def linearise(
    cfg: RigConfig, x0: np.ndarray, valve0: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, b, c_force, c_velocity): dx/dt = A dx + b d(valve), measured force = c_force dx and
    measured velocity = c_velocity dx, by central differences; the driving actuator's position
    loop (proportional, setpoint held) is closed inside A, as it is on the rig."""
    from rig.plant.params import P_A, plant_params
    from rig.plant.physics import (
        S_SP1,
        S_SP2,
        S_SPOS,
        S_SVEL,
        U_DRIVE_VALVE,
        U_VALVE,
        derivatives,
        healthy_inputs,
    )

    p = plant_params(cfg)
    u0 = healthy_inputs(valve0, solenoid=True)
    n = x0.shape[0]

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        dx = np.zeros(n)
        derivatives(x, u, p, dx)
        return dx

    a = np.zeros((n, n))
    for i in range(n):
        h = 1e-6 * max(abs(x0[i]), 1.0)
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        a[:, i] = (f(xp, u0) - f(xm, u0)) / (2 * h)
    up, um = u0.copy(), u0.copy()
    up[U_VALVE] += 1e-6
    um[U_VALVE] -= 1e-6
    b = (f(x0, up) - f(x0, um)) / 2e-6
    up, um = u0.copy(), u0.copy()
    up[U_DRIVE_VALVE] += 1e-6
    um[U_DRIVE_VALVE] -= 1e-6
    b_drive = (f(x0, up) - f(x0, um)) / 2e-6
    a[:, S_SPOS] -= b_drive * cfg.driving_actuator.position_gain_1_m
    c = np.zeros(n)
    c[S_SP1] = p[P_A]
    c[S_SP2] = -p[P_A]
    cv = np.zeros(n)
    cv[S_SVEL] = 1.0
    return a, b, c, cv


def plant_response(
    a: np.ndarray, b: np.ndarray, cs: list[np.ndarray], w: np.ndarray, period_s: float, delay_s: float
) -> list[np.ndarray]:
    """Responses of each output c in cs per valve command at angular frequencies w, with the hold
    and the I/O delay."""
    n = a.shape[0]
    eye = np.eye(n)
    sol = np.array([np.linalg.solve(1j * wi * eye - a, b) for wi in w])
    zoh = (1 - np.exp(-1j * w * period_s)) / (1j * w * period_s) * np.exp(-1j * w * delay_s)
    return [(sol @ c) * zoh for c in cs]


def frequency_grid(period_s: float, n: int = 1500) -> np.ndarray:
    nyquist = math.pi / period_s
    return np.logspace(math.log10(2 * math.pi * 0.05), math.log10(0.98 * nyquist), n)


# --- both metering sides of the valve ----------------------------------------------------------------

# The opening a side is linearised at when the operating point sits at null (zero force): well above
# the central-difference step (1e-6), so the derivative sees one pair of edges only.
MIN_OPENING = 1e-4


@dataclass(frozen=True)
class PlantPoint:
    """The plant linearised at one operating force with the spool open to one side.

    side +1: supply -> line 1 and line 2 -> return; -1 the other pair. At a loaded point one side
    meters oil into the loaded line (flow gain sqrt(p_s - p_L)), the other lets it out
    (sqrt(p_s + p_L)); the operating point's own spool opening (the leakage it makes up) is kept,
    mirrored for the other side, so each side has its own edges' flow and pressure coefficients."""

    force_N: float
    side: int
    opening: float  # |spool| the side was linearised at (units of rated opening)
    w: np.ndarray
    force_response: np.ndarray  # measured force per valve command, with the hold and the delay
    velocity_response: np.ndarray  # measured velocity per valve command

    @property
    def metering(self) -> str:
        """'metering' (into the loaded line), 'relieving' (out of it), or the spool side at zero force."""
        if self.force_N == 0.0:
            return "spool +" if self.side > 0 else "spool -"
        return "metering" if self.side * self.force_N > 0 else "relieving"


def side_state(x0: np.ndarray, side: int) -> np.ndarray:
    """The operating state with the spool on ``side`` of null at the operating point's own opening."""
    from rig.plant.physics import S_SPOOL, S_SPOOL_V

    xs = x0.copy()
    xs[S_SPOOL] = side * max(abs(float(x0[S_SPOOL])), MIN_OPENING)
    xs[S_SPOOL_V] = 0.0
    return xs


def plant_point(cfg: RigConfig, force_N: float, side: int, x0: np.ndarray, w: np.ndarray) -> PlantPoint:
    from rig.plant.physics import S_SPOOL

    xs = side_state(x0, side)
    a, b, c, cv = linearise(cfg, xs)
    p, pv = plant_response(a, b, [c, cv], w, 1.0 / cfg.control.rate_Hz, cfg.simulation.command_delay_s)
    return PlantPoint(force_N, side, abs(float(xs[S_SPOOL])), w, p, pv)


def plant_points(cfg: RigConfig, forces_N: tuple[float, ...], w: np.ndarray) -> list[PlantPoint]:
    """Both sides at every force (one operating point per force)."""
    out: list[PlantPoint] = []
    for force in forces_N:
        x0 = operating_point(cfg, force)
        out.extend(plant_point(cfg, force, side, x0, w) for side in (1, -1))
    return out
