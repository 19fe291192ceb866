"""The adaptive force control law of Figure 6 and equations (1) to (6), discrete at 1 kHz.

It knows nothing of I/O: ``step(measurements) -> valve command``, its state an explicit array, its
parameters a frozen dataclass. Signals (valve units are fractions of rated servovalve current):

  F   = A (p1 - p2)                                   force feedback
  V_I = sat( G_p * integral( deadband(F_c - F) ) )    integrator, saturated (section 5)
  V_P = H_p (tau_z3 s + 1) / (tau_p3 s + 1) F         lag network, tau_p3 = 3 tau_z3, eq. (1)
  V_D = H_D s / (tau_d s + 1) F                       derivative feedback (filtered)
  d   = (V_I - V_P - V_D) + H_s (v_f + tau_z5 dv_f/dt)   the two flow demands (valve units at no load)
  sigma = (w / d) ln cosh(d / w)                      metering direction of the command, -1 .. 1
  V_C = X(F, sigma) (V_I - V_P - V_D)                 X of eq. (2), per metering side
  V_S = Y(F, sigma) H_s (v_f + tau_z5 dv_f/dt)        G_v(s) eq. (3), H_s eq. (4), tau_z5 eq. (5),
                                                      Y eq. (6); v_f = v / (tau_v s + 1)
  V_A = sat(V_C + V_S)                                to the servovalve D/A

X and Y make up the servovalve's flow gain at load, which depends on which pair of edges meters:
into the loaded line it passes sqrt(p_s - p_L), out of it sqrt(p_s + p_L); both are taken at the
direction the command opens the valve, blended smoothly across null (docs/control-law.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

from rig.config import RigConfig
from rig.control.blocks import (
    dead_band,
    first_order_step,
    metered_command,
    saturate,
    tustin_first_order,
)


@dataclass(frozen=True)
class LawParams:
    """Parameters of the force law (units in names; see rig.config.Control and SpeedCompensation)."""

    period_s: float
    area_m2: float
    supply_Pa: float
    dead_band_N: float
    integrator_gain_1_N_s: float
    integrator_limit: float
    proportional_gain_1_N: float
    lag_zero_s: float
    lag_pole_s: float
    derivative_gain_s_N: float
    derivative_filter_s: float
    x_delta_Pa: float
    x_load_coefficient: float
    metering_blend: float
    comp_gain_s_m: float
    comp_lead_s: float
    velocity_filter_s: float
    acceleration_filter_s: float
    y_delta_Pa: float
    y_load_coefficient: float
    valve_limit: float

    @classmethod
    def from_config(cls, cfg: RigConfig) -> LawParams:
        c, sc = cfg.control, cfg.speed_compensation
        return cls(
            period_s=1.0 / c.rate_Hz,
            area_m2=cfg.actuator.area_m2,
            supply_Pa=cfg.hydraulics.supply_pressure_Pa,
            dead_band_N=c.dead_band_N,
            integrator_gain_1_N_s=c.integrator_gain_1_N_s,
            integrator_limit=c.integrator_limit,
            proportional_gain_1_N=c.proportional_gain_1_N,
            lag_zero_s=c.lag_zero_time_constant_s,
            lag_pole_s=c.lag_pole_ratio * c.lag_zero_time_constant_s,
            derivative_gain_s_N=c.derivative_gain_s_N,
            derivative_filter_s=c.derivative_filter_s,
            x_delta_Pa=c.x_delta_Pa,
            x_load_coefficient=c.x_load_coefficient,
            metering_blend=c.metering_blend,
            comp_gain_s_m=sc.gain_s_m,
            comp_lead_s=sc.lead_time_constant_s,
            velocity_filter_s=sc.velocity_filter_s,
            acceleration_filter_s=sc.acceleration_filter_s,
            y_delta_Pa=sc.y_delta_Pa,
            y_load_coefficient=sc.y_load_coefficient,
            valve_limit=c.valve_command_limit,
        )

    def to_array(self) -> np.ndarray:
        """The compiled step's parameter vector (K_* indices), with the discretised filters."""
        t = self.period_s
        lag = tustin_first_order(
            self.proportional_gain_1_N * self.lag_zero_s, self.proportional_gain_1_N, self.lag_pole_s, 1.0, t
        )
        der = tustin_first_order(self.derivative_gain_s_N, 0.0, self.derivative_filter_s, 1.0, t)
        acc = tustin_first_order(1.0, 0.0, self.acceleration_filter_s, 1.0, t)
        vel = tustin_first_order(0.0, 1.0, self.velocity_filter_s, 1.0, t)
        return np.array(
            [
                t,
                self.area_m2,
                self.supply_Pa,
                self.dead_band_N,
                self.integrator_gain_1_N_s,
                self.integrator_limit,
                *lag,
                *der,
                *acc,
                self.x_delta_Pa,
                self.x_load_coefficient,
                self.comp_gain_s_m,
                self.comp_lead_s,
                self.y_delta_Pa,
                self.y_load_coefficient,
                self.valve_limit,
                *vel,
                self.metering_blend,
            ]
        )


# Parameter vector indices
K_T, K_A, K_PS, K_DB, K_GP, K_VI_LIM = 0, 1, 2, 3, 4, 5
K_LAG0, K_LAG1, K_LAGD = 6, 7, 8
K_DER0, K_DER1, K_DERD = 9, 10, 11
K_ACC0, K_ACC1, K_ACCD = 12, 13, 14
K_XD, K_KX, K_HS, K_TZ5, K_YD, K_KY, K_VLIM = 15, 16, 17, 18, 19, 20, 21
K_VEL0, K_VEL1, K_VELD = 22, 23, 24
K_MW = 25  # blend width w of the metering direction (valve units)
N_LAW_PARAMS = 26

# State vector indices
Z_VI, Z_F, Z_VP, Z_VD, Z_V, Z_ACC, Z_INIT, Z_VF = 0, 1, 2, 3, 4, 5, 6, 7
N_LAW_STATES = 8

# Output vector indices (LawOutput fields in the same order); the supervisor logs 2..8 (V_I .. Y)
OUTPUT_NAMES = ("valve_command", "force_N", "V_I", "V_P", "V_D", "V_C", "V_S", "X", "Y", "metering_direction")


@njit(cache=True)
def law_step(
    k: np.ndarray,
    z: np.ndarray,
    force_command: float,
    p1: float,
    p2: float,
    velocity: float,
    compensation_on: bool,
    out: np.ndarray,
) -> None:
    """One control period: update state z in place and write the outputs (OUTPUT_NAMES order)."""
    f = k[K_A] * (p1 - p2)
    if z[Z_INIT] == 0.0:  # start bumpless: filters see a constant past
        z[Z_F] = f
        z[Z_VP] = f * (k[K_LAG0] + k[K_LAG1]) / (1.0 + k[K_LAGD])
        z[Z_VD] = 0.0
        z[Z_V] = velocity
        z[Z_VF] = velocity
        z[Z_ACC] = 0.0
        z[Z_INIT] = 1.0
    vi = z[Z_VI] + k[K_GP] * k[K_T] * dead_band(force_command - f, k[K_DB])
    vi = saturate(vi, k[K_VI_LIM])
    vp = first_order_step(f, z[Z_F], z[Z_VP], k[K_LAG0], k[K_LAG1], k[K_LAGD])
    vd = first_order_step(f, z[Z_F], z[Z_VD], k[K_DER0], k[K_DER1], k[K_DERD])
    vf = first_order_step(velocity, z[Z_V], z[Z_VF], k[K_VEL0], k[K_VEL1], k[K_VELD])
    acc = first_order_step(vf, z[Z_VF], z[Z_ACC], k[K_ACC0], k[K_ACC1], k[K_ACCD])
    vc0 = vi - vp - vd  # flow demands in valve units at zero load: the loop's and the compensation's
    vs0 = k[K_HS] * (vf + k[K_TZ5] * acc) if compensation_on else 0.0
    _, x, y, sigma = metered_command(vc0, vs0, f, k[K_A], k[K_PS], k[K_XD], k[K_KX], k[K_YD], k[K_KY], k[K_MW])
    vc = x * vc0
    vs = y * vs0
    va = saturate(vc + vs, k[K_VLIM])
    z[Z_VI] = vi
    z[Z_F] = f
    z[Z_VP] = vp
    z[Z_VD] = vd
    z[Z_V] = velocity
    z[Z_VF] = vf
    z[Z_ACC] = acc
    out[0] = va
    out[1] = f
    out[2] = vi
    out[3] = vp
    out[4] = vd
    out[5] = vc
    out[6] = vs
    out[7] = x
    out[8] = y
    out[9] = sigma


@dataclass(frozen=True, slots=True)
class LawOutput:
    valve_command: float
    force_N: float
    V_I: float
    V_P: float
    V_D: float
    V_C: float
    V_S: float
    X: float
    Y: float
    metering_direction: float


class AdaptiveForceLaw:
    """The force controller object the supervisor calls once per period."""

    def __init__(self, params: LawParams) -> None:
        self.params = params
        self._k = params.to_array()
        self.state = np.zeros(N_LAW_STATES)
        self._out = np.zeros(len(OUTPUT_NAMES))

    @classmethod
    def from_config(cls, cfg: RigConfig) -> AdaptiveForceLaw:
        return cls(LawParams.from_config(cfg))

    def reset(self) -> None:
        """Forget all history (integrator and filters): used whenever the loop is (re)closed."""
        self.state[:] = 0.0

    def step(
        self, force_command_N: float, p1_Pa: float, p2_Pa: float, velocity_m_s: float, compensation_on: bool
    ) -> LawOutput:
        law_step(self._k, self.state, force_command_N, p1_Pa, p2_Pa, velocity_m_s, compensation_on, self._out)
        return LawOutput(*self._out.tolist())

    def step_array(
        self, force_command_N: float, p1_Pa: float, p2_Pa: float, velocity_m_s: float, compensation_on: bool
    ) -> np.ndarray:
        """As step, returning the shared output array (OUTPUT_NAMES order) without building an object."""
        law_step(self._k, self.state, force_command_N, p1_Pa, p2_Pa, velocity_m_s, compensation_on, self._out)
        return self._out

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(parameters, state, outputs): the arrays ``law_step`` works on, for a compiled caller."""
        return self._k, self.state, self._out

    def describe(self) -> dict[str, float]:
        return asdict(self.params)
