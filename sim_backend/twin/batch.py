"""The batched twin: N closed loops of the demonstrator, one per configuration, stepped together.

    batch = TwinBatch([cfg_a, cfg_b, ...], seeds=[1, 2, ...])
    batch.arm()                                   # ARMING -> ARMED, as the supervisor arms
    rec = batch.run(force_N, position_m, comp, record=Recording(("force", "dp")))

Each case owns the arrays of one SimulatedRig (plant state, node memory, noise, faults) and of one
force law, stacked on a leading case axis; sim_backend.twin.kernel advances all of them for a
whole stretch of cycles per call, in parallel over cases, with no Python per cycle. Programs are
per cycle: force command target (N), position setpoint (m) and speed compensation (1/0, NaN:
unchanged), one row of values shared by every case or one per case. A case's noise is its own
seeded numpy generator, drawn in blocks as SimulatedRig draws it, so a case equals a SimulatedRig
with the same configuration, seed and commands, sample by sample (tests/test_twin_batch.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal

from rig.analysis.oscillation import band_floor_Hz
from rig.backend import COMMAND_FIELDS, SAMPLE_FIELDS
from rig.channels import CONTROL_INDEX, TRUTH_INDEX
from rig.config import RigConfig
from rig.control.law import N_LAW_STATES, OUTPUT_NAMES, LawParams
from rig.errors import ConfigError
from rig.plant.params import plant_params
from rig.plant.physics import N_STATES, initial_state
from sim_backend.faults import Fault, fault_table
from sim_backend.io_node import (
    M_NOISE_ROW,
    Q_ADC_LEVELS,
    Q_DAC_TOP,
    Q_STD,
    initial_inputs,
    initial_memory,
    node_measure,
    node_params,
)
from sim_backend.sensors import N_MEASURED, NOISE_WIDTH
from sim_backend.twin import kernel as K

# The period step batches use unless told otherwise: the split step (rig.plant.split), one plant
# substep on each side of the I/O delay when armed (more when the state is stiffer). docs/twin.md
# gives its step-halving figures.
FAST_SIMULATION = {"integrator": "split", "substeps": 2}
NOISE_ROWS = 2048  # noise rows per case and refill (a seed's numbers do not depend on it)
IDEAL_CODES = float(2**40)  # converter codes of an ideal A/D and D/A (fits want a smooth twin)
HF_WINDOW_S = 0.1  # averaging time of the running high-frequency rms of F - F_c


@dataclass(frozen=True)
class Recording:
    """What to keep of each cycle: channel names (rig.channels CONTROL names, or ``truth.<name>``
    for the simulator's truth) for the cases listed (None: every case)."""

    channels: tuple[str, ...]
    cases: tuple[int, ...] | None = None
    dtype: type = np.float64

    def codes(self) -> np.ndarray:
        out = []
        for name in self.channels:
            if name.startswith("truth."):
                key = name[len("truth.") :]
                if key not in TRUTH_INDEX:
                    raise ConfigError(f"recording: no truth channel {key!r} (known: {', '.join(TRUTH_INDEX)})")
                out.append(K.N_ROW + TRUTH_INDEX[key])
            elif name in CONTROL_INDEX:
                out.append(CONTROL_INDEX[name])
            else:
                raise ConfigError(f"recording: no channel {name!r} (known: {', '.join(CONTROL_INDEX)})")
        return np.asarray(out, dtype=np.int64)

    @property
    def wants_truth(self) -> bool:
        return any(c.startswith("truth.") for c in self.channels)


def fast(cfg: RigConfig) -> RigConfig:
    """``cfg`` with the batches' period step (FAST_SIMULATION), recorded as a change of the file."""
    s = cfg.simulation
    if all(getattr(s, k) == v for k, v in FAST_SIMULATION.items()):
        return cfg
    return cfg.replace(simulation=FAST_SIMULATION)


def trip_levels(cfg: RigConfig) -> tuple[float, int, float, int]:
    """(force N, persistence, stroke m, persistence) of the configuration's trip detectors on force (or
    dp, through the area) and position; the actuator's maximum force and half stroke when it has none."""
    force, fp, stroke, xp = cfg.actuator.max_force_N, 1, 0.5 * cfg.actuator.stroke_total_m, 1
    for d in cfg.limits.detector:
        if d.action != "trip" or d.kind != "level":
            continue
        level = min(d.abs_max, max(abs(d.low), abs(d.high)) if math.isfinite(d.high) else d.abs_max)
        if d.channel == "dp":
            level *= cfg.actuator.area_m2
        if d.channel in ("force", "dp") and level < force:
            force, fp = level, d.persistence_cycles
        elif d.channel == "position" and level < stroke:
            stroke, xp = level, d.persistence_cycles
    return force, fp, stroke, xp


def case_limits(cfg: RigConfig, oscillation_trip_N: float, band_low_Hz: float) -> np.ndarray:
    """The kernel's per-case limits (kernel.LIM_*) from a configuration."""
    rate = cfg.control.rate_Hz
    s = cfg.supervisor
    lim = np.zeros(K.N_LIM)
    lim[K.LIM_AREA] = cfg.actuator.area_m2
    lim[K.LIM_FMAX] = cfg.actuator.max_force_N
    lim[K.LIM_RAMP_STEP] = s.force_ramp_rate_N_s / rate
    lim[K.LIM_ARM_LINE] = s.arm_min_line_pressure_Pa
    lim[K.LIM_ARM_SUPPLY] = s.arm_min_supply_pressure_Pa
    lim[K.LIM_ARM_TIMEOUT] = s.arm_timeout_s
    lim[K.LIM_TRIP_F], lim[K.LIM_PERSIST_F], lim[K.LIM_TRIP_X], lim[K.LIM_PERSIST_X] = trip_levels(cfg)
    lim[K.LIM_OSC_TRIP] = oscillation_trip_N
    edge = min(band_low_Hz, 0.45 * rate)
    b, a = signal.butter(2, edge, btype="highpass", fs=rate)
    lim[K.LIM_HP : K.LIM_HP + 5] = (b[0], b[1], b[2], a[1], a[2])
    lim[K.LIM_MS_ALPHA] = min(1.0, 1.0 / (HF_WINDOW_S * rate))
    lim[K.LIM_VLIM] = cfg.control.valve_command_limit
    return lim


def _program(values: np.ndarray | float, n_cases: int, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    if a.ndim == 0:
        raise ConfigError(f"program {name}: one value per cycle expected, got a scalar")
    if a.ndim == 1:
        return np.broadcast_to(a, (n_cases, a.shape[0]))
    if a.ndim != 2 or a.shape[0] != n_cases:
        raise ConfigError(f"program {name}: shape {a.shape}: expected (cycles,) or ({n_cases}, cycles)")
    return a


class TwinBatch:
    """N twins with their force laws and sequences; see the module docstring."""

    def __init__(
        self,
        configs: Sequence[RigConfig],
        seeds: Sequence[int] | None = None,
        *,
        noise: bool = True,
        ideal_converters: bool = False,
        faults: Sequence[Iterable[Fault]] | None = None,
        oscillation_trip_N: float = math.inf,
        band_low_Hz: float | None = None,
        trips: bool = True,
    ) -> None:
        if not configs:
            raise ConfigError("twin batch: no cases")
        n = len(configs)
        rates = {c.control.rate_Hz for c in configs}
        if len(rates) != 1:
            raise ConfigError(f"twin batch: control.rate_Hz differs between cases ({sorted(rates)}): one per batch")
        self.configs = list(configs)
        self.n = n
        self.rate_Hz = rates.pop()
        self.period_s = 1.0 / self.rate_Hz
        self.seeds = [c.simulation.seed for c in configs] if seeds is None else [int(s) for s in seeds]
        if len(self.seeds) != n:
            raise ConfigError(f"twin batch: {len(self.seeds)} seeds for {n} cases")
        self.noise_on = noise
        self.p = np.stack([plant_params(c) for c in configs])
        self.q = np.stack([node_params(c) for c in configs])
        if not noise:
            self.q[:, Q_STD : Q_STD + N_MEASURED] = 0.0
        if ideal_converters:
            self.q[:, Q_ADC_LEVELS] = IDEAL_CODES
            self.q[:, Q_DAC_TOP] = IDEAL_CODES
        self.law_k = np.stack([LawParams.from_config(c).to_array() for c in configs])
        self.law_z = np.zeros((n, N_LAW_STATES))
        self.law_out = np.zeros((n, len(OUTPUT_NAMES)))
        self.x = np.stack([initial_state(p) for p in self.p])
        self.u = np.stack([initial_inputs() for _ in range(n)])
        self.work = np.empty((n, 5, N_STATES))
        self.m = np.stack([initial_memory(q) for q in self.q])
        fault_lists = [list(f) for f in faults] if faults is not None else [[] for _ in range(n)]
        if len(fault_lists) != n:
            raise ConfigError(f"twin batch: {len(fault_lists)} fault lists for {n} cases")
        rows = max(1, max(len(f) for f in fault_lists))
        self.faults = np.stack([fault_table(f, rows) for f in fault_lists])
        self.cmd = np.zeros((n, len(COMMAND_FIELDS)))
        self.sample = np.zeros((n, len(SAMPLE_FIELDS)))
        self.noise = np.zeros((n, NOISE_ROWS, NOISE_WIDTH))
        self._rngs = [np.random.default_rng(s) for s in self.seeds] if noise else []
        for c in range(n):
            if noise:
                self._rngs[c].standard_normal(out=self.noise[c])
            node_measure(self.x[c], self.q[c], self.m[c], self.faults[c], self.noise[c], self.sample[c])
        band = band_floor_Hz(None) if band_low_Hz is None else band_low_Hz
        osc = oscillation_trip_N if trips else math.inf
        self.lim = np.stack([case_limits(c, osc, band) for c in configs])
        if not trips:
            self.lim[:, [K.LIM_TRIP_F, K.LIM_TRIP_X]] = math.inf
        self.sq = np.zeros((n, K.N_SEQ))
        self.sq[:, K.SQ_STATE] = K.ST_READY
        self.sq[:, K.SQ_XC] = math.nan
        self.sq[:, K.SQ_T_ARMED] = math.nan
        self.sq[:, K.SQ_T_TRIP] = math.nan
        self.sq[:, K.SQ_COMP] = [1.0 if c.speed_compensation.enabled else 0.0 for c in configs]
        self._status = np.zeros(n, dtype=np.int64)

    # -- what the cases are doing -------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        return self.sq[:, K.SQ_STATE].copy()

    @property
    def tripped(self) -> np.ndarray:
        return self.sq[:, K.SQ_DONE] > 0.5

    def trip_causes(self, c: int) -> list[str]:
        bits = int(self.sq[c, K.SQ_TRIP])
        return [name for bit, name in K.TRIP_NAMES.items() if bits & bit]

    def envelope(self, c: int) -> dict[str, float]:
        sq = self.sq[c]
        return {
            "max_abs_force_N": float(sq[K.SQ_MAX_F]),
            "max_abs_position_m": float(sq[K.SQ_MAX_X]),
            "max_abs_velocity_m_s": float(sq[K.SQ_MAX_V]),
            "max_abs_force_error_N": float(sq[K.SQ_MAX_E]),
            "max_hf_rms_N": float(sq[K.SQ_MAX_HF]),
            "armed_at_s": float(sq[K.SQ_T_ARMED]),
            "trip_at_s": float(sq[K.SQ_T_TRIP]),
        }

    # -- running --------------------------------------------------------------------------------
    def arm(self, record: Recording | None = None) -> tuple[np.ndarray | None, np.ndarray]:
        """Energise every case and run it until it arms (the supervisor's checks), plus the one cycle
        in which its run starts, or until it trips on the arming timeout: each case on its own clock,
        so a case's run does not depend on the others'. Returns the recording (rows past a case's
        arming are NaN) and the cycles each case took."""
        ready = self.sq[:, K.SQ_STATE] == K.ST_READY
        self.sq[ready, K.SQ_STATE] = K.ST_ARMING
        limit = int(math.ceil(float(self.lim[:, K.LIM_ARM_TIMEOUT].max()) * self.rate_Hz)) + 2
        zeros = np.zeros(limit)
        keep = np.full(limit, math.nan)
        pos = np.zeros(self.n)
        rec, _ = self._advance(K.MODE_ARM, zeros, keep, keep, None, None, record, pos)
        return rec, pos.astype(np.int64)

    def run(
        self,
        force_N: np.ndarray,
        position_m: np.ndarray,
        compensation: np.ndarray,
        record: Recording | None = None,
    ) -> np.ndarray | None:
        """Run a program (one row per cycle) from the armed state, force command ramped in as the
        supervisor ramps it; returns the recording (slots, cycles, channels) if asked."""
        return self._advance(K.MODE_RUN, force_N, position_m, compensation, None, None, record)[0]

    def replay(
        self,
        state: np.ndarray,
        solenoid: np.ndarray,
        force_N: np.ndarray,
        position_m: np.ndarray,
        compensation: np.ndarray,
        record: Recording | None = None,
    ) -> np.ndarray | None:
        """Replay logged rows: each cycle's supervisor state, solenoid, force command, position setpoint
        and compensation as the log holds them; the law runs where the log's loop was closed."""
        return self._advance(K.MODE_REPLAY, force_N, position_m, compensation, state, solenoid, record)[0]

    def _advance(
        self,
        mode: int,
        fc: np.ndarray,
        xc: np.ndarray,
        comp: np.ndarray,
        st: np.ndarray | None,
        sol: np.ndarray | None,
        record: Recording | None,
        pos: np.ndarray | None = None,
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """Advance every case through the program; returns the recording and the cycles each case ran."""
        n = self.n
        fc_p = _program(fc, n, "force_N")
        cycles = fc_p.shape[1]
        xc_p = _program(xc, n, "position_m")
        comp_p = _program(comp, n, "compensation")
        st_p = _program(st if st is not None else np.zeros(cycles), n, "state")
        sol_p = _program(sol if sol is not None else np.zeros(cycles), n, "solenoid")
        for name, a in (("position_m", xc_p), ("compensation", comp_p), ("state", st_p), ("solenoid", sol_p)):
            if a.shape[1] != cycles:
                raise ConfigError(f"program {name}: {a.shape[1]} cycles where force_N has {cycles}")
        if record is not None:
            cols = record.codes()
            cases = range(n) if record.cases is None else record.cases
            slot = np.full(n, -1, dtype=np.int64)
            for i, c in enumerate(cases):
                slot[c] = i
            rec: np.ndarray = np.full((len(cases), cycles, len(cols)), np.nan, dtype=record.dtype)
            truth = record.wants_truth
        else:
            cols = np.zeros(0, dtype=np.int64)
            slot = np.full(n, -1, dtype=np.int64)
            rec = np.zeros((1, 1, 1))
            truth = False
        pos = np.zeros(n) if pos is None else pos
        status = self._status
        while True:
            status[:] = 0
            K.advance(
                self.x,
                self.u,
                self.work,
                self.p,
                self.q,
                self.m,
                self.faults,
                self.noise,
                self.cmd,
                self.sample,
                self.law_k,
                self.law_z,
                self.law_out,
                self.sq,
                self.lim,
                mode,
                fc_p,
                xc_p,
                comp_p,
                st_p,
                sol_p,
                cycles,
                pos,
                not self.noise_on,
                rec,
                slot,
                0,
                cols,
                truth,
                status,
            )
            need = np.flatnonzero(status == K.NEED_NOISE)
            if need.size == 0:
                break
            for case in need.tolist():
                self._rngs[case].standard_normal(out=self.noise[case])
                self.m[case, M_NOISE_ROW] = 0.0
        return (rec if record is not None else None), pos
