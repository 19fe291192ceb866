"""The simulated demonstrator: physics + integrator + I/O node, one control period at a time.

``SimulatedRig.step(command)`` applies a command (through the D/A, the shutoff solenoid and the
driving actuator's own position loop), integrates the physics over one period with fixed RK4
substeps (more when the state is stiff), and samples the transducers. Everything random comes from
one seeded generator, so a run is deterministic for a given seed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from rig.backend import STATUS_OUTPUTS_DISABLED, STATUS_SENSOR_FAULT, STATUS_WATCHDOG, Command, Sample
from rig.channels import TRUTH_CHANNELS
from rig.config import RigConfig
from rig.control.position import PositionController, PositionParams
from rig.plant.params import P_A, plant_params
from rig.plant.physics import (
    N_INPUTS,
    S_BYPASS,
    S_P1,
    S_P2,
    S_PSV,
    S_SPOOL,
    S_SPOS,
    S_VD,
    S_VZ,
    S_XD,
    S_Z,
    U_BYPASS_FORCE,
    U_DRIVE_VALVE,
    U_SOLENOID,
    U_SPOOL_JAM,
    U_SUPPLY_ON,
    U_VALVE,
    actuator_flows,
    advance_period,
    healthy_inputs,
    initial_state,
)
from sim_backend.faults import Fault
from sim_backend.sensors import MEASURED, NoiseSource, ReadOut, quantise_bipolar

# Noise columns
_N_P1, _N_P2, _N_VEL, _N_POS, _N_SUP, _N_BURST = range(6)


class SimulatedRig:
    """The digital twin of the paper's demonstrator (section 4), stepped at the control rate."""

    def __init__(
        self,
        config: RigConfig,
        seed: int | None = None,
        faults: Iterable[Fault] = (),
        substep_factor: int = 1,
        watchdog_periods: int = 0,
    ) -> None:
        self.config = config
        self.params = plant_params(config)
        self.period_s = 1.0 / config.control.rate_Hz
        self.seed = config.simulation.seed if seed is None else seed
        self.n_sub_min = config.simulation.substeps * substep_factor
        self.margin = config.simulation.stability_margin / substep_factor
        self.faults: list[Fault] = list(faults)
        self.watchdog_periods = watchdog_periods
        self.delay_s = min(config.simulation.command_delay_s, 0.999 * self.period_s)
        self.position_loop = PositionController(PositionParams.from_config(config))
        self._noise = NoiseSource(self.seed, 6)
        s = config.sensors
        self._p_range = (s.pressure_min_Pa, s.pressure_max_Pa)
        self._v_range = (-s.velocity_max_m_s, s.velocity_max_m_s)
        self._x_range = (-s.position_max_m, s.position_max_m)
        self._bits = s.adc_bits
        self._dac_bits = s.dac_bits
        self._readout = ReadOut(
            std=[
                s.pressure_noise_Pa,
                s.pressure_noise_Pa,
                s.velocity_noise_m_s,
                s.position_noise_m,
                s.pressure_noise_Pa,
            ],
            lo=[s.pressure_min_Pa, s.pressure_min_Pa, -s.velocity_max_m_s, -s.position_max_m, s.pressure_min_Pa],
            hi=[s.pressure_max_Pa, s.pressure_max_Pa, s.velocity_max_m_s, s.position_max_m, s.pressure_max_Pa],
            bits=s.adc_bits,
        )
        self._vlim = config.control.valve_command_limit
        self.x = initial_state(self.params)
        self.u = healthy_inputs()
        self._u_old = np.zeros(N_INPUTS)
        self._work = np.empty((5, self.x.shape[0]))
        self.t_s = 0.0
        self.seq = 0
        self.outputs_enabled = False
        self._valve_echo = 0.0
        self._solenoid_effective = False
        self._since_command = 0
        self._stuck: dict[str, float] = {}
        self._watchdog = False
        self.last_substeps = self.n_sub_min
        self.sample = self._measure()

    # -- I/O node -------------------------------------------------------------------------------
    def _active(self, kind: str) -> list[Fault]:
        if not self.faults:
            return []
        return [f for f in self.faults if f.kind == kind and f.active(self.t_s)]

    def comm_lost(self) -> bool:
        return bool(self._active("comm_loss"))

    def step(self, command: Command | None) -> Sample:
        """Apply ``command`` (None: nothing arrived this period), advance one period, sample."""
        faulty = bool(self.faults)
        if command is not None and not (faulty and self.comm_lost()):
            self._since_command = 0
            valve = command.valve_command if self.outputs_enabled else 0.0
            if not math.isfinite(valve):
                valve = 0.0
            valve = quantise_bipolar(max(-self._vlim, min(self._vlim, valve)), self._vlim, self._dac_bits)
            solenoid = bool(command.solenoid_energise and self.outputs_enabled)
            self._setpoint = command.position_setpoint_m
        else:
            self._since_command += 1
            valve = self._valve_echo
            solenoid = self._solenoid_effective
        watchdog = self.watchdog_periods > 0 and self._since_command >= self.watchdog_periods
        if watchdog:  # a real I/O node drops the solenoid when commands stop arriving
            valve, solenoid = 0.0, False
        if not (faulty and self._active("shutoff_stuck")):
            self._solenoid_effective = solenoid
        self._valve_echo = valve
        self._watchdog = watchdog
        u = self.u
        u_old = self._u_old
        u_old[:] = u
        u[U_VALVE] = valve
        u[U_SOLENOID] = 1.0 if self._solenoid_effective else 0.0
        setpoint = getattr(self, "_setpoint", 0.0)
        u[U_DRIVE_VALVE] = self.position_loop.step(setpoint, self.x[S_SPOS])
        if faulty:
            u[U_SUPPLY_ON] = 0.0 if self._active("supply_loss") else 1.0
            jam = self._active("valve_jammed")
            u[U_SPOOL_JAM] = jam[0].value if jam else math.nan
            if self._active("bypass_stuck_open"):
                u[U_BYPASS_FORCE] = 1.0
            elif self._active("bypass_stuck_closed"):
                u[U_BYPASS_FORCE] = 0.0 if self.x[S_BYPASS] < 0.5 else -1.0  # sticks once it has closed
            else:
                u[U_BYPASS_FORCE] = -1.0
        # The previous command holds until the new one has been computed and output (I/O latency).
        self.last_substeps = advance_period(
            self.x, u_old, u, self.params, self.period_s, self.delay_s, self.n_sub_min, self.margin, self._work
        )
        self.t_s += self.period_s
        if not (faulty and self.comm_lost()):
            self.seq += 1
            self.sample = self._measure()
        return self.sample

    def _measure(self) -> Sample:
        x = self.x
        raw = self._noise.next()
        extra = self._readout.extra
        extra[:] = 0.0
        status = 0
        if self.faults:
            for f in self._active("noise_burst"):
                extra[MEASURED.index(f.channel)] += float(f.value) * float(raw[_N_BURST])
        v = self._readout.read(x, raw).tolist()
        if self.faults:
            stuck_now = {f.channel for f in self._active("sensor_stuck")}
            for ch in list(self._stuck):
                if ch not in stuck_now:
                    del self._stuck[ch]
            for ch in stuck_now:
                i = MEASURED.index(ch)
                if ch not in self._stuck:
                    self._stuck[ch] = getattr(self.sample, _SAMPLE_FIELD[ch])
                v[i] = self._stuck[ch]
            for f in self._active("sensor_dropout"):
                v[MEASURED.index(f.channel)] = math.nan
                status |= STATUS_SENSOR_FAULT
        if self._watchdog:
            status |= STATUS_WATCHDOG
        if not self.outputs_enabled:
            status |= STATUS_OUTPUTS_DISABLED
        return Sample(
            seq=self.seq,
            t_s=self.t_s,
            p1_Pa=v[0],
            p2_Pa=v[1],
            velocity_m_s=v[2],
            position_m=v[3],
            supply_pressure_Pa=v[4],
            valve_command=self._valve_echo,
            solenoid_energised=self._solenoid_effective,
            bypass_open=bool(x[S_BYPASS] > 0.5),
            status=status,
        )

    # -- truth ----------------------------------------------------------------------------------
    def truth_row(self) -> np.ndarray:
        """True plant values in rig.channels.TRUTH_CHANNELS order."""
        x, p = self.x, self.params
        q1, q2, _, _ = actuator_flows(x, self.u, p)
        return np.array(
            [
                x[S_P1],
                x[S_P2],
                p[P_A] * (x[S_P1] - x[S_P2]),
                x[S_XD] - x[S_Z],
                x[S_VD] - x[S_VZ],
                x[S_XD],
                x[S_Z],
                x[S_SPOOL],
                x[S_PSV],
                x[S_BYPASS],
                0.5 * (q1 - q2),
            ]
        )

    def truth(self) -> dict[str, float]:
        return {c.name: float(v) for c, v in zip(TRUTH_CHANNELS, self.truth_row(), strict=True)}


_SAMPLE_FIELD = {
    "p1": "p1_Pa",
    "p2": "p2_Pa",
    "velocity": "velocity_m_s",
    "position": "position_m",
    "supply_pressure": "supply_pressure_Pa",
}
