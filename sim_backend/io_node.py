"""The simulated I/O node and plant as one compiled control period: a command in, a sample out.

``node_step`` does in one compiled call what the demonstrator's I/O node and hydraulics do in a
period: take the command (outputs enable, the valve through the 16-bit D/A, the shutoff solenoid,
the driving actuator's position setpoint), run the node's watchdog and the injected faults, run the
driving actuator's own position loop, integrate the plant (rig.plant.physics.advance_period) and
sample the transducers (seeded noise, 16-bit A/D, sensor faults, status bits). Everything it reads
or changes is an explicit float array; it creates no Python object, so the 1 kHz cycle stays cheap.
``truth_into`` fills the true plant values only when someone asks for them.

The arrays of one closed loop (one *case*):
  x       (N_STATES,)            plant state, rig.plant.physics S_*
  u       (2, N_INPUTS)          plant inputs: row 0 the previous period's (held for the I/O delay), row 1 this one's
  work    (5, N_STATES)          integrator scratch
  p       (N_PARAMS,)            plant parameters, rig.plant.params.plant_params
  q       (N_NODE_PARAMS,)       node parameters Q_*, :func:`node_params` (Q_INTEGRATOR picks RK4 or the split step)
  m       (N_NODE_MEMORY,)       node memory M_*, :func:`initial_memory`
  faults  (n, N_FAULT_COLUMNS)   sim_backend.faults.fault_table (rows of NO_FAULT are ignored)
  noise   (rows, NOISE_WIDTH)    standard-normal draws, one row per sample; m[M_NOISE_ROW] is the next
  cmd     (len(COMMAND_FIELDS),) the command, rig.backend.COMMAND_FIELDS order
  sample  (len(SAMPLE_FIELDS),)  the node's latest sample, rig.backend.SAMPLE_FIELDS order

A batched twin (many independent loops at once) stacks each array on a leading case axis and calls the
step per case from a parallel loop; nothing in it is shared between cases::

    @njit(parallel=True)
    def advance_cases(x, u, work, p, q, m, faults, noise, cmd, fresh, sample):
        for c in prange(x.shape[0]):
            node_step(x[c], u[c], work[c], p[c], q[c], m[c], faults[c], noise[c], cmd[c], fresh[c], sample[c])

Fault tables of different lengths are padded with NO_FAULT rows (fault_table(faults, rows)); each
case's noise may hold a whole segment's draws from its own seeded generator (consecutive blocks of
a numpy Generator are one long draw, so a seed gives the numbers SimulatedRig's blocks give).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rig.backend import COMMAND_INDEX, SAMPLE_INDEX, STATUS_OUTPUTS_DISABLED, STATUS_SENSOR_FAULT, STATUS_WATCHDOG
from rig.config import RigConfig
from rig.control.position import PositionParams, flow_gain_correction
from rig.plant.params import P_A
from rig.plant.physics import (
    N_INPUTS,
    S_BYPASS,
    S_P1,
    S_P2,
    S_PLD,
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
)
from rig.plant.split import CACHE_SIZE as SPLIT_CACHE_SIZE
from rig.plant.split import advance_period_split
from sim_backend.faults import (
    F_CHANNEL,
    F_DURATION,
    F_KIND,
    F_START,
    F_VALUE,
    FK_BYPASS_STUCK_CLOSED,
    FK_BYPASS_STUCK_OPEN,
    FK_COMM_LOSS,
    FK_NOISE_BURST,
    FK_SENSOR_DROPOUT,
    FK_SENSOR_STUCK,
    FK_SHUTOFF_STUCK,
    FK_SUPPLY_LOSS,
    FK_VALVE_JAMMED,
)
from sim_backend.sensors import N_MEASURED, NOISE_BURST, adc_levels, dac_top, quantise, quantise_bipolar, source_state

# Node parameters (q): the period and integrator settings, the converters, the loops, the watchdog.
Q_PERIOD = 0  # control period, s
Q_DELAY = 1  # I/O latency: the previous inputs hold this long into the period, s
Q_N_SUB_MIN = 2  # fewest RK4 substeps per period
Q_MARGIN = 3  # stability margin of the substep choice
Q_VALVE_LIMIT = 4  # valve command clamp and D/A full scale (normalised)
Q_DAC_TOP = 5  # highest D/A code
Q_WATCHDOG_PERIODS = 6  # periods without a command before the node drops its outputs; 0: no watchdog
Q_POSITION_GAIN = 7  # driving actuator position loop: proportional gain, 1/m
Q_POSITION_FEEDFORWARD = 8  # and velocity feed-forward, s/m
Q_ADC_LEVELS = 9  # highest A/D code
Q_LO = 10  # A/D range low end per measured channel (N_MEASURED entries), SI units
Q_HI = Q_LO + N_MEASURED  # high end
Q_STD = Q_HI + N_MEASURED  # noise standard deviation
Q_INTEGRATOR = Q_STD + N_MEASURED  # INTEGRATOR_CODES: 0 RK4 (rig.plant.physics), 1 split (rig.plant.split)
Q_PRESSURE_SPAN = Q_INTEGRATOR + 1  # driving actuator's valve: p_s - p_r its edges share, Pa (flow-gain correction)
N_NODE_PARAMS = Q_PRESSURE_SPAN + 1
INTEGRATOR_CODES = {"rk4": 0.0, "split": 1.0}

# Node memory (m): what the node carries from one period to the next. Flags are 1.0 / 0.0.
M_SEQ = 0  # sequence number of the latest sample
M_T = 1  # node time, s
M_ENABLED = 2  # outputs enabled (armed)
M_VALVE_ECHO = 3  # valve command the D/A is holding
M_SOLENOID = 4  # shutoff solenoid as the valve responds
M_SETPOINT = 5  # driving actuator position setpoint, m
M_SETPOINT_PREV = 6  # position loop: the previous period's setpoint, m
M_HAS_SETPOINT_PREV = 7  # position loop: a previous setpoint exists
M_SINCE_COMMAND = 8  # periods since the last command arrived
M_WATCHDOG = 9  # the watchdog has dropped the outputs
M_NOISE_ROW = 10  # next unused row of the noise block
M_SUBSTEPS = 11  # RK4 substeps of the last period
M_HAS_SAMPLE = 12  # a sample has been taken (a stuck sensor holds the previous one)
M_STUCK = 13  # per measured channel: stuck now (N_MEASURED entries)
M_STUCK_VALUE = M_STUCK + N_MEASURED  # per measured channel: the value it is stuck at
M_SPLIT_CACHE = M_STUCK_VALUE + N_MEASURED  # the split integrator's coefficients (rig.plant.split.CACHE_SIZE)
N_NODE_MEMORY = M_SPLIT_CACHE + SPLIT_CACHE_SIZE

# Field positions, from rig.backend's orders.
_C_VALVE = COMMAND_INDEX["valve_command"]
_C_SOLENOID = COMMAND_INDEX["solenoid_energise"]
_C_SETPOINT = COMMAND_INDEX["position_setpoint_m"]
_S_SEQ = SAMPLE_INDEX["seq"]
_S_T = SAMPLE_INDEX["t_s"]
_S_MEASURED = SAMPLE_INDEX["p1_Pa"]  # the N_MEASURED channels follow in rig.channels.SENSOR_CHANNELS order
_S_VALVE = SAMPLE_INDEX["valve_command"]
_S_SOLENOID = SAMPLE_INDEX["solenoid_energised"]
_S_BYPASS = SAMPLE_INDEX["bypass_open"]
_S_STATUS = SAMPLE_INDEX["status"]


def node_params(config: RigConfig, substep_factor: int = 1, watchdog_periods: int = 0) -> np.ndarray:
    """The node parameter array (Q_*) of a configuration."""
    period_s = 1.0 / config.control.rate_Hz
    s, d = config.sensors, config.driving_actuator
    q = np.zeros(N_NODE_PARAMS)
    q[Q_PERIOD] = period_s
    q[Q_DELAY] = min(config.simulation.command_delay_s, 0.999 * period_s)
    q[Q_N_SUB_MIN] = config.simulation.substeps * substep_factor
    q[Q_MARGIN] = config.simulation.stability_margin / substep_factor
    q[Q_VALVE_LIMIT] = config.control.valve_command_limit
    q[Q_DAC_TOP] = dac_top(s.dac_bits)
    q[Q_WATCHDOG_PERIODS] = watchdog_periods
    q[Q_POSITION_GAIN] = d.position_gain_1_m
    q[Q_POSITION_FEEDFORWARD] = d.velocity_feedforward_s_m
    q[Q_ADC_LEVELS] = adc_levels(s.adc_bits)
    q[Q_INTEGRATOR] = INTEGRATOR_CODES[config.simulation.integrator]
    q[Q_PRESSURE_SPAN] = PositionParams.from_config(config).pressure_span_Pa
    ranges = (
        (s.pressure_min_Pa, s.pressure_max_Pa, s.pressure_noise_Pa),  # p1
        (s.pressure_min_Pa, s.pressure_max_Pa, s.pressure_noise_Pa),  # p2
        (-s.velocity_max_m_s, s.velocity_max_m_s, s.velocity_noise_m_s),  # velocity
        (-s.position_max_m, s.position_max_m, s.position_noise_m),  # position
        (s.pressure_min_Pa, s.pressure_max_Pa, s.pressure_noise_Pa),  # supply pressure
    )
    for i, (lo, hi, std) in enumerate(ranges):
        q[Q_LO + i], q[Q_HI + i], q[Q_STD + i] = lo, hi, std
    return q


def initial_memory(q: np.ndarray) -> np.ndarray:
    """The node's memory at power-up: outputs disabled, nothing commanded, no sample yet."""
    m = np.zeros(N_NODE_MEMORY)
    m[M_SUBSTEPS] = q[Q_N_SUB_MIN]
    m[M_SPLIT_CACHE : M_SPLIT_CACHE + SPLIT_CACHE_SIZE] = math.nan  # empty: NaN keys match nothing
    return m


def initial_inputs() -> np.ndarray:
    """The (2, N_INPUTS) input rows at power-up: no previous inputs, a healthy rig at rest."""
    u = np.zeros((2, N_INPUTS))
    u[1] = healthy_inputs()
    return u


@njit(cache=True)
def _active(faults: np.ndarray, f: int, t: float) -> bool:
    start = faults[f, F_START]
    return t >= start and t < start + faults[f, F_DURATION]


@njit(cache=True)
def _any_active(faults: np.ndarray, kind: int, t: float) -> bool:
    for f in range(faults.shape[0]):
        if faults[f, F_KIND] == kind and _active(faults, f, t):
            return True
    return False


@njit(cache=True)
def _first_active_value(faults: np.ndarray, kind: int, t: float) -> float:
    """The value of the first active fault of ``kind`` in table order; NaN if none is active."""
    for f in range(faults.shape[0]):
        if faults[f, F_KIND] == kind and _active(faults, f, t):
            return faults[f, F_VALUE]
    return math.nan


@njit(cache=True)
def _clamp(value: float, lo: float, hi: float) -> float:
    """max(lo, min(hi, value)) with Python's semantics (a NaN value gives hi)."""
    v = value if value < hi else hi
    return v if v > lo else lo


@njit(cache=True)
def position_loop(q: np.ndarray, m: np.ndarray, measured_m: float, load_pressure_Pa: float) -> float:
    """The driving actuator's position loop, u = c (K (r - x) + K_ff dr/dt) clamped to +/-1, where c
    (rig.control.position.flow_gain_correction) gives the loaded valve its no-load flow per command on
    the side it opens, so the drive tracks its disturbance alike at every force the specimen pushes with.

    The compiled twin of rig.control.position.PositionController (the same law, the same first
    period without feed-forward); tests hold the two together.
    """
    r = m[M_SETPOINT]
    r_prev = m[M_SETPOINT_PREV] if m[M_HAS_SETPOINT_PREV] > 0.5 else r
    m[M_SETPOINT_PREV] = r
    m[M_HAS_SETPOINT_PREV] = 1.0
    v = q[Q_POSITION_GAIN] * (r - measured_m) + q[Q_POSITION_FEEDFORWARD] * (r - r_prev) / q[Q_PERIOD]
    v *= flow_gain_correction(v, load_pressure_Pa, q[Q_PRESSURE_SPAN])
    return _clamp(v, -1.0, 1.0)


@njit(cache=True)
def node_measure(
    x: np.ndarray, q: np.ndarray, m: np.ndarray, faults: np.ndarray, noise: np.ndarray, sample: np.ndarray
) -> None:
    """Sample the transducers into ``sample`` at the node's present time and seq, using one noise row."""
    row = int(m[M_NOISE_ROW])
    if row >= noise.shape[0]:
        raise IndexError("io_node: noise block exhausted; refill it when node_step returns True")
    m[M_NOISE_ROW] = row + 1
    t = m[M_T]
    first = m[M_HAS_SAMPLE] < 0.5
    levels = q[Q_ADC_LEVELS]
    burst = noise[row, NOISE_BURST]
    status = 0
    for i in range(N_MEASURED):
        extra = 0.0
        stuck = False
        dropout = False
        for f in range(faults.shape[0]):
            if faults[f, F_CHANNEL] != i or not _active(faults, f, t):
                continue
            kind = faults[f, F_KIND]
            if kind == FK_NOISE_BURST:
                extra += faults[f, F_VALUE] * burst
            elif kind == FK_SENSOR_STUCK:
                stuck = True
            elif kind == FK_SENSOR_DROPOUT:
                dropout = True
        raw = x[source_state(i)] + noise[row, i] * q[Q_STD + i] + extra
        v = quantise(raw, q[Q_LO + i], q[Q_HI + i], levels)
        if stuck:
            if m[M_STUCK + i] < 0.5:  # the fault began: hold what the channel reported last
                m[M_STUCK + i] = 1.0
                m[M_STUCK_VALUE + i] = v if first else sample[_S_MEASURED + i]
            v = m[M_STUCK_VALUE + i]
        else:
            m[M_STUCK + i] = 0.0
        if dropout:
            v = math.nan
            status |= STATUS_SENSOR_FAULT
        sample[_S_MEASURED + i] = v
    if m[M_WATCHDOG] > 0.5:
        status |= STATUS_WATCHDOG
    if m[M_ENABLED] < 0.5:
        status |= STATUS_OUTPUTS_DISABLED
    sample[_S_SEQ] = m[M_SEQ]
    sample[_S_T] = t
    sample[_S_VALVE] = m[M_VALVE_ECHO]
    sample[_S_SOLENOID] = m[M_SOLENOID]
    sample[_S_BYPASS] = 1.0 if x[S_BYPASS] > 0.5 else 0.0
    sample[_S_STATUS] = status
    m[M_HAS_SAMPLE] = 1.0


@njit(cache=True)
def node_step(
    x: np.ndarray,
    u: np.ndarray,
    work: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    m: np.ndarray,
    faults: np.ndarray,
    noise: np.ndarray,
    cmd: np.ndarray,
    fresh: bool,
    sample: np.ndarray,
) -> bool:
    """One control period: apply ``cmd`` (``fresh`` False: nothing arrived), integrate, sample.

    A lost link (comm_loss) neither takes the command nor sends a sample; ``sample`` then keeps the
    last one (same seq). Returns True when the noise block is used up: refill it before the next call.
    """
    t = m[M_T]
    enabled = m[M_ENABLED] > 0.5
    if fresh and not _any_active(faults, FK_COMM_LOSS, t):
        m[M_SINCE_COMMAND] = 0.0
        valve = cmd[_C_VALVE] if enabled else 0.0
        if not math.isfinite(valve):
            valve = 0.0
        vlim = q[Q_VALVE_LIMIT]
        valve = quantise_bipolar(_clamp(valve, -vlim, vlim), vlim, q[Q_DAC_TOP])
        solenoid = cmd[_C_SOLENOID] > 0.5 and enabled
        m[M_SETPOINT] = cmd[_C_SETPOINT]
    else:
        m[M_SINCE_COMMAND] += 1.0
        valve = m[M_VALVE_ECHO]
        solenoid = m[M_SOLENOID] > 0.5
    watchdog = q[Q_WATCHDOG_PERIODS] > 0.0 and m[M_SINCE_COMMAND] >= q[Q_WATCHDOG_PERIODS]
    if watchdog:  # a real I/O node drops the solenoid when commands stop arriving
        valve = 0.0
        solenoid = False
    if not _any_active(faults, FK_SHUTOFF_STUCK, t):
        m[M_SOLENOID] = 1.0 if solenoid else 0.0
    m[M_VALVE_ECHO] = valve
    m[M_WATCHDOG] = 1.0 if watchdog else 0.0

    u_old = u[0]
    u_new = u[1]
    for i in range(u_new.shape[0]):
        u_old[i] = u_new[i]
    u_new[U_VALVE] = valve
    u_new[U_SOLENOID] = m[M_SOLENOID]
    u_new[U_DRIVE_VALVE] = position_loop(q, m, x[S_SPOS], x[S_PLD])
    u_new[U_SUPPLY_ON] = 0.0 if _any_active(faults, FK_SUPPLY_LOSS, t) else 1.0
    u_new[U_SPOOL_JAM] = _first_active_value(faults, FK_VALVE_JAMMED, t)
    if _any_active(faults, FK_BYPASS_STUCK_OPEN, t):
        u_new[U_BYPASS_FORCE] = 1.0
    elif _any_active(faults, FK_BYPASS_STUCK_CLOSED, t):
        u_new[U_BYPASS_FORCE] = 0.0 if x[S_BYPASS] < 0.5 else -1.0  # sticks once it has closed
    else:
        u_new[U_BYPASS_FORCE] = -1.0
    # The previous command holds until the new one has been computed and output (I/O latency).
    if q[Q_INTEGRATOR] > 0.5:
        cache = m[M_SPLIT_CACHE : M_SPLIT_CACHE + SPLIT_CACHE_SIZE]
        m[M_SUBSTEPS] = advance_period_split(
            x, u_old, u_new, p, q[Q_PERIOD], q[Q_DELAY], int(q[Q_N_SUB_MIN]), q[Q_MARGIN], work, cache
        )
    else:
        m[M_SUBSTEPS] = advance_period(
            x, u_old, u_new, p, q[Q_PERIOD], q[Q_DELAY], int(q[Q_N_SUB_MIN]), q[Q_MARGIN], work
        )
    m[M_T] = t + q[Q_PERIOD]
    if not _any_active(faults, FK_COMM_LOSS, m[M_T]):
        m[M_SEQ] += 1.0
        node_measure(x, q, m, faults, noise, sample)
    return m[M_NOISE_ROW] >= noise.shape[0]


@njit(cache=True)
def truth_into(x: np.ndarray, u: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """True plant values in rig.channels.TRUTH_CHANNELS order, for the inputs ``u`` now applied."""
    q1, q2, _, _ = actuator_flows(x, u, p)
    out[0] = x[S_P1]
    out[1] = x[S_P2]
    out[2] = p[P_A] * (x[S_P1] - x[S_P2])
    out[3] = x[S_XD] - x[S_Z]
    out[4] = x[S_VD] - x[S_VZ]
    out[5] = x[S_XD]
    out[6] = x[S_Z]
    out[7] = x[S_SPOOL]
    out[8] = x[S_PSV]
    out[9] = x[S_BYPASS]
    out[10] = 0.5 * (q1 - q2)


@njit(cache=True)
def copy_into(src: np.ndarray, out: np.ndarray) -> None:
    """out[:] = src for short 1-D arrays, without a Python slice."""
    for i in range(src.shape[0]):
        out[i] = src[i]
