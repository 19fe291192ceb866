"""Compiled kernels of the batched twin: N independent closed loops, a whole stretch of cycles per call.

One cycle of one case does what the supervisor's cycle and the simulated backend do in a control
period: read the node's latest sample, run the sequence (arming checks, the force command's ramp
in), run the force law where the loop is closed (rig.control.law.law_step, called in
:func:`force_law` only), fill the period's row (rig.channels.CONTROL_CHANNELS order), write the
command and step the node (sim_backend.io_node.node_step: the simulator backend's own period, so
a case and a SimulatedRig fed the same commands agree sample by sample). Each case also keeps its
envelope and trip checks (force, stroke, oscillation, a state gone non-finite): a case that trips
stops there, as the supervisor would end its run, and says why and when.

Cases run in parallel (numba prange); nothing is shared between them. A call returns early for a
case whose noise block is used up (``NEED_NOISE``); the Python side refills it and calls again.

Arrays (leading axis: case): the node's (sim_backend.io_node), the law's (k, z, out), ``sq``
(N_SEQ: the sequence, envelope and trip record, SQ_*), ``lim`` (N_LIM: per-case limits, LIM_*),
``pos`` (cycles each case has done of the present call's program), and the program: per cycle
force command target, position setpoint and speed compensation (NaN: leave it as it is).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rig.backend import COMMAND_INDEX, SAMPLE_INDEX
from rig.channels import CONTROL_INDEX, TRUTH_CHANNELS
from rig.config.limits import STATE_LABELS
from rig.control.law import law_step
from rig.plant.physics import N_STATES
from sim_backend.io_node import M_ENABLED, M_NOISE_ROW, Q_PERIOD, node_step, truth_into

# Supervisor state codes (the 'state' channel), from the configuration's copy of the lifecycle's labels.
ST_READY = float(STATE_LABELS.index("ready"))
ST_ARMING = float(STATE_LABELS.index("arming"))
ST_ARMED = float(STATE_LABELS.index("armed"))
ST_RUNNING = float(STATE_LABELS.index("running"))
ST_HOLDING = float(STATE_LABELS.index("holding"))
ST_STOPPING = float(STATE_LABELS.index("stopping"))
ST_TRIPPED = float(STATE_LABELS.index("tripped"))

# Sequence, envelope and trip record of a case (sq).
SQ_STATE = 0  # supervisor state code of the case
SQ_FC = 1  # force command in force (after the ramp in), N
SQ_RAMP = 2  # 1 while the force command ramps in towards the procedure's
SQ_COMP = 3  # speed compensation on
SQ_XC = 4  # position setpoint, m (NaN: not yet taken from the measured position)
SQ_LOOP = 5  # the force loop ran last cycle (its state is reset when it closes again)
SQ_T_ARMED = 6  # time the case armed, s (NaN: not armed)
SQ_TRIP = 7  # TRIP_* bits
SQ_T_TRIP = 8  # time of the trip, s (NaN: none)
SQ_MAX_F = 9  # largest |F| measured while the loop ran, N
SQ_MAX_X = 10  # largest |x| measured, m
SQ_MAX_V = 11  # largest |v| measured, m/s
SQ_MAX_E = 12  # largest |F - F_c| while running, N
SQ_MAX_HF = 13  # largest running high-frequency rms of F - F_c, N
SQ_HP = 14  # high-pass filter state (x1, x2, y1, y2) of F - F_c
SQ_MS = 18  # exponentially weighted mean square of the high-passed error, N^2
SQ_N_F = 19  # consecutive cycles beyond the force trip level
SQ_N_X = 20  # consecutive cycles beyond the stroke trip level
SQ_DONE = 21  # 1 once the case has tripped: it advances no more
N_SEQ = 22

# Per-case limits and constants (lim).
LIM_AREA = 0  # actuator area: F = A (p1 - p2), m^2
LIM_FMAX = 1  # force command clamp, N
LIM_RAMP_STEP = 2  # ramp-in step per cycle, N
LIM_ARM_LINE = 3  # arming: both line pressures at least this, Pa
LIM_ARM_SUPPLY = 4  # arming: supply pressure at least this, Pa
LIM_ARM_TIMEOUT = 5  # arming: trip when not armed after this, s
LIM_TRIP_F = 6  # trip when |F| exceeds this for LIM_PERSIST_F cycles, N
LIM_PERSIST_F = 7
LIM_TRIP_X = 8  # trip when |x| exceeds this for LIM_PERSIST_X cycles, m
LIM_PERSIST_X = 9
LIM_OSC_TRIP = 10  # trip when the running HF rms of F - F_c exceeds this, N (inf: never)
LIM_HP = 11  # high-pass biquad b0, b1, b2, a1, a2
LIM_MS_ALPHA = 16  # weight of a new sample in the mean square
LIM_VLIM = 17  # valve command clamp
N_LIM = 18

# Trip causes (SQ_TRIP bits).
TRIP_FORCE = 1
TRIP_STROKE = 2
TRIP_OSCILLATION = 4
TRIP_NONFINITE = 8
TRIP_ARMING = 16
TRIP_NAMES = {
    TRIP_FORCE: "force",
    TRIP_STROKE: "stroke",
    TRIP_OSCILLATION: "oscillation",
    TRIP_NONFINITE: "non-finite state",
    TRIP_ARMING: "arming timeout",
}

# Program modes.
MODE_ARM = 0  # each case: ARMING -> ARMED on the supervisor's checks, then one cycle of the run's start
MODE_RUN = 1  # run the program (from the run's start: the force command ramps in)
MODE_REPLAY = 2  # replay a log: the program holds each row's state, solenoid and commands as logged

# Return codes per case (the pos array keeps the cycles done).
NEED_NOISE = 1

N_ROW = len(CONTROL_INDEX)
N_TRUTH = len(TRUTH_CHANNELS)
_S_SEQ, _S_T = SAMPLE_INDEX["seq"], SAMPLE_INDEX["t_s"]
_S_P1, _S_P2, _S_PS = SAMPLE_INDEX["p1_Pa"], SAMPLE_INDEX["p2_Pa"], SAMPLE_INDEX["supply_pressure_Pa"]
_S_V, _S_X, _S_BYPASS = SAMPLE_INDEX["velocity_m_s"], SAMPLE_INDEX["position_m"], SAMPLE_INDEX["bypass_open"]
_C_SEQ, _C_VALVE = COMMAND_INDEX["seq"], COMMAND_INDEX["valve_command"]
_C_SOL, _C_SP = COMMAND_INDEX["solenoid_energise"], COMMAND_INDEX["position_setpoint_m"]
_I = CONTROL_INDEX
I_TIME, I_SEQ, I_FC, I_F, I_P1, I_P2 = _I["time"], _I["seq"], _I["force_command"], _I["force"], _I["p1"], _I["p2"]
I_DP, I_PS, I_V, I_XC, I_X = _I["dp"], _I["supply_pressure"], _I["velocity"], _I["position_command"], _I["position"]
I_VALVE, I_LAW0, I_COMP, I_SOL = _I["valve_command"], _I["V_I"], _I["speed_compensation"], _I["solenoid"]
I_BYP, I_STATE, I_PERIOD = _I["bypass_open"], _I["state"], _I["period"]
I_LATE, I_COMPUTE = _I["lateness"], _I["compute"]
N_LAW_SIGNALS = 7  # V_I, V_P, V_D, V_C, V_S, X, Y: the law's outputs 2..8, in the row from I_LAW0


@njit(cache=True)
def force_law(
    law_k: np.ndarray,
    law_z: np.ndarray,
    force_command: float,
    p1: float,
    p2: float,
    velocity: float,
    compensation_on: bool,
    law_out: np.ndarray,
    valve_limit: float,
) -> float:
    """The force law's valve command, clamped as the supervisor's cycle clamps it (the batch's only
    call of rig.control.law.law_step)."""
    law_step(law_k, law_z, force_command, p1, p2, velocity, compensation_on, law_out)
    valve = law_out[0]
    if not math.isfinite(valve):
        return 0.0
    if valve > valve_limit:
        return valve_limit
    if valve < -valve_limit:
        return -valve_limit
    return valve


@njit(cache=True)
def _state_finite(x: np.ndarray) -> bool:
    for i in range(N_STATES):
        if not math.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def _trip(sq: np.ndarray, bits: int, t: float) -> None:
    sq[SQ_TRIP] = float(int(sq[SQ_TRIP]) | bits)
    if math.isnan(sq[SQ_T_TRIP]):
        sq[SQ_T_TRIP] = t
    sq[SQ_STATE] = ST_TRIPPED
    sq[SQ_DONE] = 1.0


@njit(cache=True)
def _checks(sq: np.ndarray, lim: np.ndarray, row: np.ndarray, running: bool, loop: bool) -> None:
    """Envelope and trips on this cycle's row (measured values, as the supervisor's limits see them)."""
    t = row[I_TIME]
    f = abs(row[I_F])
    x = abs(row[I_X])
    v = abs(row[I_V])
    if x > sq[SQ_MAX_X]:
        sq[SQ_MAX_X] = x
    if v > sq[SQ_MAX_V]:
        sq[SQ_MAX_V] = v
    if loop and f > sq[SQ_MAX_F]:
        sq[SQ_MAX_F] = f
    bits = 0
    if loop:
        if f > lim[LIM_TRIP_F]:
            sq[SQ_N_F] += 1.0
            if sq[SQ_N_F] >= lim[LIM_PERSIST_F]:
                bits |= TRIP_FORCE
        else:
            sq[SQ_N_F] = 0.0
    if x > lim[LIM_TRIP_X]:
        sq[SQ_N_X] += 1.0
        if sq[SQ_N_X] >= lim[LIM_PERSIST_X]:
            bits |= TRIP_STROKE
    else:
        sq[SQ_N_X] = 0.0
    if running:
        e = row[I_F] - row[I_FC]
        ae = abs(e)
        if ae > sq[SQ_MAX_E]:
            sq[SQ_MAX_E] = ae
        # Second-order high-pass (direct form I) of e, then an exponentially weighted mean square.
        y = (
            lim[LIM_HP] * e
            + lim[LIM_HP + 1] * sq[SQ_HP]
            + lim[LIM_HP + 2] * sq[SQ_HP + 1]
            - lim[LIM_HP + 3] * sq[SQ_HP + 2]
            - lim[LIM_HP + 4] * sq[SQ_HP + 3]
        )
        sq[SQ_HP + 1] = sq[SQ_HP]
        sq[SQ_HP] = e
        sq[SQ_HP + 3] = sq[SQ_HP + 2]
        sq[SQ_HP + 2] = y
        sq[SQ_MS] += lim[LIM_MS_ALPHA] * (y * y - sq[SQ_MS])
        hf = math.sqrt(sq[SQ_MS])
        if hf > sq[SQ_MAX_HF]:
            sq[SQ_MAX_HF] = hf
        if hf > lim[LIM_OSC_TRIP]:
            bits |= TRIP_OSCILLATION
    if not (math.isfinite(row[I_F]) and math.isfinite(row[I_X])):
        bits |= TRIP_NONFINITE
    if bits:
        _trip(sq, bits, t)


@njit(cache=True)
def _fill_row(
    row: np.ndarray,
    s: np.ndarray,
    lim: np.ndarray,
    q: np.ndarray,
    fc: float,
    xc: float,
    valve: float,
    law_out: np.ndarray,
    loop: bool,
    comp: float,
    sol: float,
    state: float,
) -> None:
    p1, p2 = s[_S_P1], s[_S_P2]
    row[I_TIME] = s[_S_T]
    row[I_SEQ] = s[_S_SEQ]
    row[I_FC] = fc
    row[I_F] = lim[LIM_AREA] * (p1 - p2)
    row[I_P1] = p1
    row[I_P2] = p2
    row[I_DP] = p1 - p2
    row[I_PS] = s[_S_PS]
    row[I_V] = s[_S_V]
    row[I_XC] = xc
    row[I_X] = s[_S_X]
    row[I_VALVE] = valve
    for i in range(N_LAW_SIGNALS):
        row[I_LAW0 + i] = law_out[2 + i] if loop else 0.0
    row[I_COMP] = comp
    row[I_SOL] = sol
    row[I_BYP] = 1.0 if s[_S_BYPASS] > 0.5 else 0.0
    row[I_STATE] = state
    row[I_PERIOD] = q[Q_PERIOD]
    row[I_LATE] = 0.0
    row[I_COMPUTE] = 0.0


@njit(cache=True)
def _record(
    rec: np.ndarray,
    slot: int,
    k: int,
    cols: np.ndarray,
    row: np.ndarray,
    truth: np.ndarray,
) -> None:
    """Columns ``cols`` of the row (codes < N_ROW) and of the truth (N_ROW + index) into rec[slot, k]."""
    for j in range(cols.shape[0]):
        code = cols[j]
        rec[slot, k, j] = row[code] if code < N_ROW else truth[code - N_ROW]


@njit(cache=True)
def _sequence(sq: np.ndarray, lim: np.ndarray, s: np.ndarray, mode: int, fc_t: float, xc_t: float, comp_t: float):
    """This cycle's (enabled, solenoid, loop closed, running) for MODE_ARM and MODE_RUN; sets SQ_FC, SQ_XC
    (a NaN position setpoint keeps the present one)."""
    state = sq[SQ_STATE]
    t = s[_S_T]
    if math.isnan(sq[SQ_XC]):
        x = s[_S_X]
        sq[SQ_XC] = x if math.isfinite(x) else 0.0
    if state == ST_ARMING:
        ok_p = s[_S_P1] >= lim[LIM_ARM_LINE] and s[_S_P2] >= lim[LIM_ARM_LINE]
        ok_s = s[_S_PS] >= lim[LIM_ARM_SUPPLY]
        ok_b = not s[_S_BYPASS] > 0.5
        if ok_p and ok_s and ok_b:
            state = ST_ARMED
            sq[SQ_T_ARMED] = t
        elif t >= lim[LIM_ARM_TIMEOUT]:
            _trip(sq, TRIP_ARMING, t)
            return False, False, False, False
    elif state == ST_ARMED:  # armed last cycle: the run starts (the supervisor's autorun), at zero force;
        sq[SQ_STATE] = ST_RUNNING  # its rows follow from the next cycle on, through the ramp in
        sq[SQ_RAMP] = 1.0
        sq[SQ_FC] = 0.0
        return True, True, True, True
    sq[SQ_STATE] = state
    if state == ST_ARMED:
        sq[SQ_FC] = 0.0
        return True, True, True, False
    if state == ST_RUNNING:
        if not math.isnan(comp_t):
            sq[SQ_COMP] = 1.0 if comp_t > 0.0 else 0.0
        fmax = lim[LIM_FMAX]
        target = max(-fmax, min(fmax, fc_t))
        if not math.isnan(xc_t):
            sq[SQ_XC] = xc_t
        if sq[SQ_RAMP] > 0.0:
            fc = sq[SQ_FC]
            step = lim[LIM_RAMP_STEP]
            fc = min(target, fc + step) if fc < target else max(target, fc - step)
            sq[SQ_FC] = fc
            if fc == target:
                sq[SQ_RAMP] = 0.0
        else:
            sq[SQ_FC] = target
        return True, True, True, True
    return True, True, False, False  # arming: energised, the loop still open


@njit(cache=True)
def _case(
    c: int,
    x: np.ndarray,
    u: np.ndarray,
    work: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    m: np.ndarray,
    faults: np.ndarray,
    noise: np.ndarray,
    cmd: np.ndarray,
    sample: np.ndarray,
    law_k: np.ndarray,
    law_z: np.ndarray,
    law_out: np.ndarray,
    sq: np.ndarray,
    lim: np.ndarray,
    mode: int,
    fc_p: np.ndarray,
    xc_p: np.ndarray,
    comp_p: np.ndarray,
    st_p: np.ndarray,
    sol_p: np.ndarray,
    n: int,
    pos: np.ndarray,
    noise_reuse: bool,
    rec: np.ndarray,
    rec_slot: np.ndarray,
    rec_k0: int,
    cols: np.ndarray,
    want_truth: bool,
    row: np.ndarray,
    truth: np.ndarray,
) -> int:
    """Advance case ``c`` from cycle pos[c] to ``n`` of the program; 0 done, NEED_NOISE to refill."""
    s = sample[c]
    sqc = sq[c]
    limc = lim[c]
    slot = rec_slot[c]
    k = int(pos[c])
    while k < n:
        if sqc[SQ_DONE] > 0.5 or (mode == MODE_ARM and sqc[SQ_STATE] == ST_RUNNING):
            break
        reset = False
        if mode == MODE_REPLAY:
            state = st_p[c, k]
            reset = state == ST_ARMED and sqc[SQ_STATE] != ST_ARMED  # ARMED's entry resets the law
            sol_on = sol_p[c, k] > 0.5
            enabled = state >= ST_ARMING and state <= ST_STOPPING
            loop = sol_on and state >= ST_ARMED and state <= ST_STOPPING
            running = state == ST_RUNNING
            fc = fc_p[c, k]
            xc = xc_p[c, k]
            sqc[SQ_COMP] = 1.0 if comp_p[c, k] > 0.5 else 0.0
            sqc[SQ_FC] = fc
            sqc[SQ_XC] = xc
            sqc[SQ_STATE] = state
        else:
            enabled, sol_on, loop, running = _sequence(sqc, limc, s, mode, fc_p[c, k], xc_p[c, k], comp_p[c, k])
            if sqc[SQ_DONE] > 0.5:
                break
            fc = sqc[SQ_FC]
            xc = sqc[SQ_XC]
            state = sqc[SQ_STATE]
        lk = law_k[c]
        lz = law_z[c]
        lo = law_out[c]
        if loop:
            if sqc[SQ_LOOP] < 0.5 or reset:
                lz[:] = 0.0  # the loop closes: the law starts bumpless from the present feedback
            valve = force_law(lk, lz, fc, s[_S_P1], s[_S_P2], s[_S_V], sqc[SQ_COMP] > 0.5, lo, limc[LIM_VLIM])
            sqc[SQ_LOOP] = 1.0
        else:
            valve = 0.0
            sqc[SQ_LOOP] = 0.0
        sol = 1.0 if sol_on else 0.0
        _fill_row(row, s, limc, q[c], fc, xc, valve, lo, loop, sqc[SQ_COMP], sol, state)
        if want_truth:
            truth_into(x[c], u[c, 1], p[c], truth)
        if slot >= 0:
            _record(rec, slot, k - rec_k0, cols, row, truth)
        _checks(sqc, limc, row, running, loop)
        if sqc[SQ_DONE] > 0.5:
            k += 1
            break
        cc = cmd[c]
        cc[_C_SEQ] = row[I_SEQ]
        cc[_C_VALVE] = valve
        cc[_C_SOL] = sol
        cc[_C_SP] = xc
        m[c, M_ENABLED] = 1.0 if enabled else 0.0
        exhausted = node_step(x[c], u[c], work[c], p[c], q[c], m[c], faults[c], noise[c], cc, True, s)
        k += 1
        if not _state_finite(x[c]):
            _trip(sqc, TRIP_NONFINITE, s[_S_T])
            break
        if exhausted:
            if noise_reuse:
                m[c, M_NOISE_ROW] = 0.0
            else:
                pos[c] = k
                return NEED_NOISE
    pos[c] = k if sqc[SQ_DONE] < 0.5 else n
    return 0


@njit(parallel=True, cache=True)
def advance(
    x: np.ndarray,
    u: np.ndarray,
    work: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    m: np.ndarray,
    faults: np.ndarray,
    noise: np.ndarray,
    cmd: np.ndarray,
    sample: np.ndarray,
    law_k: np.ndarray,
    law_z: np.ndarray,
    law_out: np.ndarray,
    sq: np.ndarray,
    lim: np.ndarray,
    mode: int,
    fc_p: np.ndarray,
    xc_p: np.ndarray,
    comp_p: np.ndarray,
    st_p: np.ndarray,
    sol_p: np.ndarray,
    n: int,
    pos: np.ndarray,
    noise_reuse: bool,
    rec: np.ndarray,
    rec_slot: np.ndarray,
    rec_k0: int,
    cols: np.ndarray,
    want_truth: bool,
    status: np.ndarray,
) -> None:
    """Advance every case to cycle ``n`` of the program (each from its own pos); status[c] says
    whether case c stopped for noise (NEED_NOISE) or is done (0)."""
    for c in prange(x.shape[0]):
        row = np.empty(N_ROW)
        truth = np.zeros(N_TRUTH)
        status[c] = _case(
            c,
            x,
            u,
            work,
            p,
            q,
            m,
            faults,
            noise,
            cmd,
            sample,
            law_k,
            law_z,
            law_out,
            sq,
            lim,
            mode,
            fc_p,
            xc_p,
            comp_p,
            st_p,
            sol_p,
            n,
            pos,
            noise_reuse,
            rec,
            rec_slot,
            rec_k0,
            cols,
            want_truth,
            row,
            truth,
        )
