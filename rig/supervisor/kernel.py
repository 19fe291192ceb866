"""The compiled cycle: sequences, force law and the outputs of one control period, on flat arrays.

``cycle_step`` is one call per period: it takes the period's sample, advances the state's sequence
(arming checks, the procedure's setpoint with its start ramp, hold timeout, the stop ramp and the
release of the shutoff valve), fires the sequence's own triggers through the lifecycle's compiled
tables (``apply_transition``, the one place entry actions are applied), runs the force law where the
loop is closed and fills the period's row (rig.channels.CONTROL_CHANNELS order). It creates no Python
object; what it did by itself is left in a small record (rig.supervisor.outputs L_*) that the Python
side turns into events afterwards. Layouts of every array: rig.supervisor.outputs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rig.channels import CONTROL_INDEX
from rig.control.law import law_step
from rig.supervisor import ring_kernels as rk
from rig.supervisor.lifecycle import TRIGGER_CODE, EntryAction, State
from rig.supervisor.outputs import (
    K_AREA,
    K_ARM_LINE_PA,
    K_ARM_SUPPLY_PA,
    K_ARM_TIMEOUT_S,
    K_DISARM_STEP,
    K_DISARM_TIMEOUT_S,
    K_FMAX,
    K_HOLD_TIMEOUT_S,
    K_PERIOD,
    K_RAMP_STEP,
    K_SAFE_SUPPLY_PA,
    K_SETTLE_S,
    K_VLIM,
    L_KIND,
    L_NEW,
    L_OLD,
    L_TRIGGER,
    L_V1,
    L_V2,
    L_V3,
    L_V4,
    LOG_REFUSED,
    LOG_RELEASE,
    LOG_SEGMENT,
    LOG_TRANSITION,
    M_BYPASS,
    M_P1,
    M_P2,
    M_POS,
    M_PS,
    M_SEQ,
    M_VEL,
    PHASE_NONE,
    PHASE_RAMP,
    PHASE_RELEASE,
    PHASE_SETTLE,
    R_ARM_TIMEOUT,
    R_ARMED,
    R_AUTORUN,
    R_BYPASS_RESPONSE,
    R_COMPLETE,
    R_HOLD_TIMEOUT,
    R_PROCEDURE_ERROR,
    R_SHUTOFF_RESPONSE,
    R_STOPPED,
    REQ_ACTIONS,
    REQ_LOG,
    REQ_WAIT_SETPOINT,
    SP_COMP,
    SP_FC,
    SP_FC_MOVING,
    SP_FLAGS,
    SP_RUN,
    SP_SEG,
    SP_TAPER,
    SP_XC,
    SP_XC_MOVING,
    SPF_END,
    SPF_ERROR,
    SPF_LAST,
    W_A_FM,
    W_A_FO,
    W_A_XM,
    W_A_XO,
    W_ACTIONS,
    W_AUTORUN,
    W_B_FM,
    W_B_FO,
    W_B_TAPER,
    W_B_XM,
    W_B_XO,
    W_COMP,
    W_FC,
    W_FORCE,
    W_HAVE_ROW,
    W_LATENESS,
    W_NLOG,
    W_PERIOD,
    W_PHASE,
    W_PHASE_T,
    W_RAMP_IN,
    W_RUN,
    W_RUN_CYCLES,
    W_SEG,
    W_SEG_K,
    W_SEG_LAST,
    W_SEG_MAX,
    W_SEG_N,
    W_SEG_SQ,
    W_SOL,
    W_SP_END,
    W_STARVED,
    W_STATE,
    W_STATE_T,
    W_T,
    W_TAPER_END_T,
    W_TARGET,
    W_TDIR,
    W_TG,
    W_TS,
    W_TT,
    W_U,
    W_VALVE,
    W_WAIT_SP,
    W_XC,
)
from rig.supervisor.ring_kernels import ring_pop, ring_push, ring_room

# state codes
S_OFF, S_READY, S_ARMING, S_ARMED = State.OFF.code, State.READY.code, State.ARMING.code, State.ARMED.code
S_RUNNING, S_HOLDING, S_STOPPING = State.RUNNING.code, State.HOLDING.code, State.STOPPING.code
S_TRIPPED, S_ESTOPPED = State.TRIPPED.code, State.ESTOPPED.code
# trigger codes the sequences fire
T_ARMED, T_RUN, T_STOP = TRIGGER_CODE["armed"], TRIGGER_CODE["run"], TRIGGER_CODE["stop"]
T_COMPLETE, T_STOPPED, T_TRIP = TRIGGER_CODE["complete"], TRIGGER_CODE["stopped"], TRIGGER_CODE["trip"]
# entry action bits
A_SAFE, A_ENERGISE, A_ZERO = EntryAction.SAFE_OUTPUTS.bit, EntryAction.ENERGISE.bit, EntryAction.ZERO_FORCE.bit
A_RAMP_IN, A_BEGIN_STOP = EntryAction.RAMP_IN.bit, EntryAction.BEGIN_STOP.bit
A_TAPER_OUT, A_TAPER_IN = EntryAction.TAPER_OUT.bit, EntryAction.TAPER_IN.bit
A_IO = EntryAction.ARM_BACKEND.bit | EntryAction.DISARM_BACKEND.bit
# row columns
_C = CONTROL_INDEX
I_TIME, I_SEQ, I_FC, I_F = _C["time"], _C["seq"], _C["force_command"], _C["force"]
I_P1, I_P2, I_DP, I_PS, I_V = _C["p1"], _C["p2"], _C["dp"], _C["supply_pressure"], _C["velocity"]
I_XC, I_X, I_VALVE = _C["position_command"], _C["position"], _C["valve_command"]
I_LAW0 = _C["V_I"]  # V_I, V_P, V_D, V_C, V_S, X, Y: the law's outputs 2..8
I_COMP, I_SOL, I_BYP, I_STATE = _C["speed_compensation"], _C["solenoid"], _C["bypass_open"], _C["state"]
I_PERIOD, I_LATE, I_COMPUTE = _C["period"], _C["lateness"], _C["compute"]
N_LAW_SIGNALS = 7


@njit(cache=True)
def _log(log: np.ndarray, w: np.ndarray, kind: float, v1: float, v2: float, v3: float, v4: float) -> int:
    n = int(w[W_NLOG])
    if n >= log.shape[0]:
        return -1
    log[n, L_KIND] = kind
    log[n, L_OLD] = w[W_STATE]
    log[n, L_NEW] = w[W_STATE]
    log[n, L_TRIGGER] = -1.0
    log[n, L_V1] = v1
    log[n, L_V2] = v2
    log[n, L_V3] = v3
    log[n, L_V4] = v4
    w[W_NLOG] = n + 1
    return n


@njit(cache=True)
def apply_transition(
    w: np.ndarray, k: np.ndarray, law_z: np.ndarray, trans: np.ndarray, entry: np.ndarray, trigger: int
) -> int:
    """Fire ``trigger`` through the transition table and take the entry actions of the state it leads
    to. Returns the new state code, or -1 (nothing changed) when the table refuses it. The backend's
    part of an entry action (arm, disarm) is left in W_ACTIONS for the Python side."""
    old = int(w[W_STATE])
    new = trans[old, trigger]
    if new < 0:
        return -1
    acts = entry[old, new]
    t = w[W_T]
    w[W_STATE] = new
    w[W_STATE_T] = t
    if acts & (A_SAFE | A_ENERGISE | A_ZERO):
        w[W_FC] = 0.0
        law_z[:] = 0.0
    if acts & A_SAFE:
        w[W_VALVE] = 0.0
        w[W_SOL] = 0.0
        w[W_RAMP_IN] = 0.0
        w[W_PHASE] = PHASE_NONE
    if acts & A_ENERGISE:
        w[W_VALVE] = 0.0
        w[W_SOL] = 1.0
    if acts & A_RAMP_IN:
        w[W_RAMP_IN] = 1.0
        w[W_SEG] = -1.0
        w[W_SEG_LAST] = 0.0
        w[W_SEG_N] = 0.0
        w[W_SEG_SQ] = 0.0
        w[W_SEG_MAX] = 0.0
        w[W_SEG_K] = 0.0
        w[W_SP_END] = 0.0
        w[W_STARVED] = 0.0
        w[W_RUN_CYCLES] = 0.0
        w[W_HAVE_ROW] = 0.0
        w[W_TG] = 1.0
        w[W_TDIR] = 0.0
        w[W_U] = 1.0
        w[W_TAPER_END_T] = math.nan
    if acts & A_TAPER_OUT:
        start_taper(w, -1.0)
    if acts & A_TAPER_IN:
        start_taper(w, 1.0)
    if acts & A_BEGIN_STOP:
        w[W_RAMP_IN] = 0.0
        if w[W_SOL] > 0.0 and old != S_ARMING:
            w[W_PHASE] = PHASE_RAMP
            w[W_PHASE_T] = t
        else:  # the loop never closed (arming) or is open already: de-energise at once
            w[W_PHASE] = PHASE_SETTLE
            w[W_PHASE_T] = t - k[K_SETTLE_S]
    io = acts & A_IO
    if io:
        w[W_ACTIONS] = float(int(w[W_ACTIONS]) | io)
    return new


@njit(cache=True)
def _fire(
    w: np.ndarray,
    k: np.ndarray,
    law_z: np.ndarray,
    trans: np.ndarray,
    entry: np.ndarray,
    log: np.ndarray,
    trigger: int,
    reason: float,
    v2: float,
    v3: float,
    v4: float,
) -> None:
    old = w[W_STATE]
    new = apply_transition(w, k, law_z, trans, entry, trigger)
    n = _log(log, w, LOG_TRANSITION if new >= 0 else LOG_REFUSED, reason, v2, v3, v4)
    if n >= 0:
        log[n, L_OLD] = old
        log[n, L_NEW] = w[W_STATE]
        log[n, L_TRIGGER] = trigger


@njit(cache=True)
def start_taper(w: np.ndarray, direction: float) -> None:
    """Begin tapering the moving part of the setpoints out (-1, a hold) or in (+1, a resume) over the
    running segment's hold taper, starting from the gain it has now: a hold during a resume's taper
    turns back from where it is, so the gain stays continuous."""
    duration = w[W_B_TAPER]
    g = min(1.0, max(0.0, w[W_TG]))
    w[W_TAPER_END_T] = math.nan
    if not duration > 0.0:  # nothing moves in this segment: the change is at once
        w[W_TG] = 1.0 if direction > 0.0 else 0.0
        w[W_TDIR] = 0.0
        if direction < 0.0:
            w[W_TAPER_END_T] = w[W_T]
        return
    # out: g = cos^2(pi s / 2T); in: g = sin^2(pi s / 2T)
    root = math.sqrt(g)
    s = math.asin(root) if direction > 0.0 else math.acos(root)
    w[W_TS] = s * 2.0 * duration / math.pi
    w[W_TT] = duration
    w[W_TDIR] = direction


@njit(cache=True)
def _taper_step(w: np.ndarray, k: np.ndarray) -> None:
    """One period of the taper in progress: the raised-cosine gain (rows read per cycle, and the
    factor on the moving part) for this cycle."""
    d = w[W_TDIR]
    if d == 0.0:
        return
    s = w[W_TS] + k[K_PERIOD]
    w[W_TS] = s
    duration = w[W_TT]
    if s >= duration:
        w[W_TG] = 1.0 if d > 0.0 else 0.0
        w[W_TDIR] = 0.0
        if d < 0.0:
            w[W_TAPER_END_T] = w[W_T]
        return
    c = math.cos(0.5 * math.pi * s / duration)
    w[W_TG] = 1.0 - c * c if d > 0.0 else c * c


@njit(cache=True)
def _take_row(w: np.ndarray, row: np.ndarray) -> None:
    """The row just read becomes the newer of the two the cycle reads between."""
    if w[W_HAVE_ROW] > 0.0:
        w[W_A_FM] = w[W_B_FM]
        w[W_A_FO] = w[W_B_FO]
        w[W_A_XM] = w[W_B_XM]
        w[W_A_XO] = w[W_B_XO]
    w[W_B_FM] = row[SP_FC]
    w[W_B_FO] = row[SP_FC_MOVING]
    w[W_B_XM] = row[SP_XC]
    w[W_B_XO] = row[SP_XC_MOVING]
    taper = row[SP_TAPER]
    w[W_B_TAPER] = taper if taper > 0.0 else 0.0
    if w[W_HAVE_ROW] == 0.0:
        w[W_A_FM] = w[W_B_FM]
        w[W_A_FO] = w[W_B_FO]
        w[W_A_XM] = w[W_B_XM]
        w[W_A_XO] = w[W_B_XO]
        w[W_HAVE_ROW] = 1.0


@njit(cache=True)
def _apply_setpoint(w: np.ndarray, k: np.ndarray) -> None:
    """This cycle's procedure setpoint: the mean read between the last two rows, plus the moving
    part scaled by the taper gain."""
    if w[W_HAVE_ROW] == 0.0:
        return
    u = w[W_U]
    g = w[W_TG]
    fm = w[W_A_FM] + u * (w[W_B_FM] - w[W_A_FM])
    fo = w[W_A_FO] + u * (w[W_B_FO] - w[W_A_FO])
    xm = w[W_A_XM] + u * (w[W_B_XM] - w[W_A_XM])
    xo = w[W_A_XO] + u * (w[W_B_XO] - w[W_A_XO])
    fmax = k[K_FMAX]
    w[W_TARGET] = max(-fmax, min(fmax, fm + g * fo))
    w[W_XC] = xm + g * xo


@njit(cache=True)
def _segment_done(w: np.ndarray, log: np.ndarray) -> None:
    """Record the running segment's figures (index, cycles, rms and max force error)."""
    if w[W_SEG] < 0.0:
        return
    n = w[W_SEG_N]
    rms = math.sqrt(w[W_SEG_SQ] / n) if n > 0.0 else math.nan
    mx = w[W_SEG_MAX] if n > 0.0 else math.nan
    _log(log, w, LOG_SEGMENT, w[W_SEG], w[W_SEG_K], rms, mx)


@njit(cache=True)
def _read_setpoints(
    w: np.ndarray,
    k: np.ndarray,
    law_z: np.ndarray,
    trans: np.ndarray,
    entry: np.ndarray,
    log: np.ndarray,
    sp_hdr: np.ndarray,
    sp_data: np.ndarray,
    sp_slot: int,
    now_ns: int,
    sp_row: np.ndarray,
) -> int:
    """Advance through the stream at the taper gain's rate (one row a cycle running, slower while a
    hold or a resume tapers, none while held) and set this cycle's setpoint. At most one row a cycle.
    Stopping (the moving part tapering out while the force ramps down) it never waits for a row and
    takes the end or an error row as the end of the rows."""
    stopping = int(w[W_STATE]) == S_STOPPING
    saved_g, saved_dir, saved_s, saved_end = w[W_TG], w[W_TDIR], w[W_TS], w[W_TAPER_END_T]
    _taper_step(w, k)
    u = w[W_U] + w[W_TG]
    if w[W_HAVE_ROW] == 0.0:
        u = 2.0  # the run's first row is read at once
    if u > 1.0 + 1e-9 and w[W_SP_END] == 0.0:
        fresh = False
        while True:
            if not ring_pop(sp_hdr, sp_data, sp_slot, sp_row, now_ns):
                if stopping:
                    break
                if w[W_WAIT_SP] > 0.0:
                    # this cycle runs again once the row is there: as if it had not begun
                    w[W_TG], w[W_TDIR], w[W_TS], w[W_TAPER_END_T] = saved_g, saved_dir, saved_s, saved_end
                    return REQ_WAIT_SETPOINT
                w[W_STARVED] += 1.0  # paced: hold the last setpoint; the stream will catch up
                break
            if sp_row[SP_RUN] != w[W_RUN]:
                continue  # left over from an earlier run's stream
            fresh = True
            break
        if not fresh:
            u = 1.0
        else:
            flags = int(sp_row[SP_FLAGS])
            if stopping and flags & (SPF_ERROR | SPF_END):
                w[W_SP_END] = 1.0
                u = 1.0
            elif flags & SPF_ERROR:
                w[W_U] = 1.0
                _fire(w, k, law_z, trans, entry, log, T_STOP, R_PROCEDURE_ERROR, 0.0, 0.0, 0.0)
                return 0
            if flags & SPF_END:
                w[W_SP_END] = 1.0
                u = 1.0
            else:
                seg = sp_row[SP_SEG]
                if seg != w[W_SEG]:
                    w[W_SEG] = seg
                    w[W_SEG_N] = 0.0
                    w[W_SEG_SQ] = 0.0
                    w[W_SEG_MAX] = 0.0
                    w[W_SEG_K] = 0.0
                    _log(log, w, LOG_SEGMENT, seg, -1.0, math.nan, math.nan)  # cycles -1: a segment begins
                comp = sp_row[SP_COMP]
                if not math.isnan(comp):
                    w[W_COMP] = 1.0 if comp > 0.0 else 0.0
                first = w[W_HAVE_ROW] == 0.0
                _take_row(w, sp_row)
                u = 1.0 if first else u - 1.0
                w[W_SEG_K] += 1.0
                if flags & SPF_LAST:
                    w[W_SEG_LAST] = 1.0
    w[W_U] = min(u, 1.0)
    if w[W_SP_END] > 0.0 and not stopping:
        _fire(w, k, law_z, trans, entry, log, T_COMPLETE, R_COMPLETE, 0.0, 0.0, 0.0)
        return 0
    _apply_setpoint(w, k)
    return 0


@njit(cache=True)
def _running(
    w: np.ndarray,
    k: np.ndarray,
    law_z: np.ndarray,
    trans: np.ndarray,
    entry: np.ndarray,
    log: np.ndarray,
    sp_hdr: np.ndarray,
    sp_data: np.ndarray,
    sp_slot: int,
    now_ns: int,
    sp_row: np.ndarray,
) -> int:
    req = _read_setpoints(w, k, law_z, trans, entry, log, sp_hdr, sp_data, sp_slot, now_ns, sp_row)
    if req != 0 or int(w[W_STATE]) != S_RUNNING:
        return req
    target = w[W_TARGET]
    if w[W_RAMP_IN] > 0.0:
        fc = w[W_FC]
        step = k[K_RAMP_STEP]
        fc = min(target, fc + step) if fc < target else max(target, fc - step)
        w[W_FC] = fc
        if fc == target:
            w[W_RAMP_IN] = 0.0
    else:
        w[W_FC] = target
    w[W_RUN_CYCLES] += 1.0
    return 0


@njit(cache=True)
def _holding(
    w: np.ndarray,
    k: np.ndarray,
    law_z: np.ndarray,
    trans: np.ndarray,
    entry: np.ndarray,
    log: np.ndarray,
    sp_hdr: np.ndarray,
    sp_data: np.ndarray,
    sp_slot: int,
    now_ns: int,
    sp_row: np.ndarray,
) -> int:
    """Held: the moving part tapers out while the stream is read ever slower, then the mean stays."""
    if w[W_TDIR] == 0.0 and w[W_TG] == 0.0:
        return 0  # fully held: nothing changes
    req = _read_setpoints(w, k, law_z, trans, entry, log, sp_hdr, sp_data, sp_slot, now_ns, sp_row)
    if req != 0 or int(w[W_STATE]) != S_HOLDING:
        return req
    target = w[W_TARGET]
    if w[W_RAMP_IN] > 0.0:  # a hold while the start ramp has not caught up: it goes on ramping
        fc = w[W_FC]
        step = k[K_RAMP_STEP]
        fc = min(target, fc + step) if fc < target else max(target, fc - step)
        w[W_FC] = fc
        if fc == target:
            w[W_RAMP_IN] = 0.0
    else:
        w[W_FC] = target
    return 0


@njit(cache=True)
def _stopping(
    w: np.ndarray,
    k: np.ndarray,
    meas: np.ndarray,
    law_z: np.ndarray,
    trans: np.ndarray,
    entry: np.ndarray,
    log: np.ndarray,
    sp_hdr: np.ndarray,
    sp_data: np.ndarray,
    sp_slot: int,
    now_ns: int,
    sp_row: np.ndarray,
) -> None:
    t = w[W_T]
    if w[W_PHASE] == PHASE_RAMP:
        if w[W_TDIR] != 0.0:  # the moving part tapers out as a hold's does (the force ramps down anyway)
            fc = w[W_FC]
            _read_setpoints(w, k, law_z, trans, entry, log, sp_hdr, sp_data, sp_slot, now_ns, sp_row)
            w[W_FC] = fc
        fc = w[W_FC]
        step = k[K_DISARM_STEP]
        w[W_FC] = min(0.0, fc + step) if fc < 0.0 else max(0.0, fc - step)
        if w[W_FC] == 0.0 and w[W_TDIR] == 0.0:
            w[W_PHASE] = PHASE_SETTLE
            w[W_PHASE_T] = t
    if w[W_PHASE] == PHASE_SETTLE and t - w[W_PHASE_T] >= k[K_SETTLE_S]:
        w[W_FC] = 0.0  # de-energise the shutoff valve: the bypass opens, the force loop opens
        w[W_SOL] = 0.0
        w[W_VALVE] = 0.0
        law_z[:] = 0.0
        w[W_PHASE] = PHASE_RELEASE
        w[W_PHASE_T] = t
        _log(log, w, LOG_RELEASE, 0.0, 0.0, 0.0, 0.0)
    if w[W_PHASE] == PHASE_RELEASE:
        supply = meas[M_PS]
        bypass_ok = meas[M_BYPASS] > 0.5
        supply_ok = supply < k[K_SAFE_SUPPLY_PA]
        if bypass_ok and supply_ok:
            _fire(w, k, law_z, trans, entry, log, T_STOPPED, R_STOPPED, supply, 0.0, 0.0)
        elif t - w[W_PHASE_T] >= k[K_DISARM_TIMEOUT_S]:
            reason = R_SHUTOFF_RESPONSE if not supply_ok else R_BYPASS_RESPONSE
            _fire(w, k, law_z, trans, entry, log, T_TRIP, reason, supply, 0.0, 0.0)


@njit(cache=True)
def sequence_step(
    w: np.ndarray,
    k: np.ndarray,
    meas: np.ndarray,
    law_z: np.ndarray,
    trans: np.ndarray,
    entry: np.ndarray,
    log: np.ndarray,
    sp_hdr: np.ndarray,
    sp_data: np.ndarray,
    sp_slot: int,
    now_ns: int,
    sp_row: np.ndarray,
) -> int:
    """The state's sequence for this period (the force feedback in W_FORCE, time in W_T)."""
    state = int(w[W_STATE])
    t = w[W_T]
    if state == S_RUNNING:
        return _running(w, k, law_z, trans, entry, log, sp_hdr, sp_data, sp_slot, now_ns, sp_row)
    if state == S_HOLDING:
        if k[K_HOLD_TIMEOUT_S] > 0.0 and t - w[W_STATE_T] >= k[K_HOLD_TIMEOUT_S]:
            _fire(w, k, law_z, trans, entry, log, T_STOP, R_HOLD_TIMEOUT, 0.0, 0.0, 0.0)
            return 0
        return _holding(w, k, law_z, trans, entry, log, sp_hdr, sp_data, sp_slot, now_ns, sp_row)
    elif state == S_ARMED:
        w[W_FC] = 0.0
        if w[W_AUTORUN] > 0.0:  # a run is waiting for 'armed': it starts once its first setpoint is there
            if sp_hdr[rk.W_WRITTEN] <= sp_hdr[rk.SLOT0 + sp_slot * rk.SLOT_WORDS + rk.S_READ]:
                return REQ_WAIT_SETPOINT if w[W_WAIT_SP] > 0.0 else 0
            w[W_AUTORUN] = 0.0
            _fire(w, k, law_z, trans, entry, log, T_RUN, R_AUTORUN, 0.0, 0.0, 0.0)
            if int(w[W_STATE]) == S_RUNNING:  # the run's first setpoint applies in the cycle it starts
                return _running(w, k, law_z, trans, entry, log, sp_hdr, sp_data, sp_slot, now_ns, sp_row)
    elif state == S_ARMING:
        p1, p2, supply = meas[M_P1], meas[M_P2], meas[M_PS]
        ok_p = p1 >= k[K_ARM_LINE_PA] and p2 >= k[K_ARM_LINE_PA]
        ok_s = supply >= k[K_ARM_SUPPLY_PA]
        ok_b = not meas[M_BYPASS] > 0.5
        if ok_p and ok_s and ok_b:
            _fire(w, k, law_z, trans, entry, log, T_ARMED, R_ARMED, t - w[W_STATE_T], p1, p2)
        elif t - w[W_STATE_T] >= k[K_ARM_TIMEOUT_S]:
            _fire(w, k, law_z, trans, entry, log, T_TRIP, R_ARM_TIMEOUT, supply, p1, p2)
    elif state == S_STOPPING:
        _stopping(w, k, meas, law_z, trans, entry, log, sp_hdr, sp_data, sp_slot, now_ns, sp_row)
    return 0


@njit(cache=True)
def fill_commands(w: np.ndarray, row: np.ndarray) -> None:
    """The outputs and the state into the row (again after a limit or a command changed them)."""
    row[I_FC] = w[W_FC]
    row[I_XC] = w[W_XC]
    row[I_VALVE] = w[W_VALVE]
    row[I_COMP] = w[W_COMP]
    row[I_SOL] = w[W_SOL]
    row[I_STATE] = w[W_STATE]


@njit(cache=True)
def control_step(
    w: np.ndarray,
    k: np.ndarray,
    meas: np.ndarray,
    row: np.ndarray,
    law_k: np.ndarray,
    law_z: np.ndarray,
    law_out: np.ndarray,
    log: np.ndarray,
) -> None:
    """The force law where the loop is closed, and the period's row."""
    state = int(w[W_STATE])
    p1, p2, vel = meas[M_P1], meas[M_P2], meas[M_VEL]
    loop = state == S_ARMED or state == S_RUNNING or state == S_HOLDING or state == S_STOPPING
    if w[W_SOL] > 0.0 and loop:
        law_step(law_k, law_z, w[W_FC], p1, p2, vel, w[W_COMP] > 0.0, law_out)
        valve = law_out[0]
        vlim = k[K_VLIM]
        if not math.isfinite(valve):
            valve = 0.0
        elif valve > vlim:
            valve = vlim
        elif valve < -vlim:
            valve = -vlim
        for i in range(N_LAW_SIGNALS):
            row[I_LAW0 + i] = law_out[2 + i]
    else:
        valve = 0.0
        for i in range(N_LAW_SIGNALS):
            row[I_LAW0 + i] = 0.0
    w[W_VALVE] = valve
    force = w[W_FORCE]
    row[I_TIME] = w[W_T]
    row[I_SEQ] = meas[M_SEQ]
    row[I_F] = force
    row[I_P1] = p1
    row[I_P2] = p2
    row[I_DP] = p1 - p2
    row[I_PS] = meas[M_PS]
    row[I_V] = vel
    row[I_X] = meas[M_POS]
    row[I_BYP] = 1.0 if meas[M_BYPASS] > 0.5 else 0.0
    row[I_PERIOD] = w[W_PERIOD]
    row[I_LATE] = w[W_LATENESS]
    fill_commands(w, row)
    if state == S_RUNNING or state == S_HOLDING:
        e = force - w[W_FC]
        if math.isfinite(e):
            w[W_SEG_N] += 1.0
            w[W_SEG_SQ] += e * e
            ae = abs(e)
            if ae > w[W_SEG_MAX]:
                w[W_SEG_MAX] = ae
        if w[W_SEG_LAST] > 0.0:  # the segment's last setpoint has been applied: its figures are final
            w[W_SEG_LAST] = 0.0
            _segment_done(w, log)


@njit(cache=True)
def cycle_step(
    w: np.ndarray,
    k: np.ndarray,
    meas: np.ndarray,
    row: np.ndarray,
    law_k: np.ndarray,
    law_z: np.ndarray,
    law_out: np.ndarray,
    trans: np.ndarray,
    entry: np.ndarray,
    log: np.ndarray,
    sp_hdr: np.ndarray,
    sp_data: np.ndarray,
    sp_slot: int,
    now_ns: int,
    sp_row: np.ndarray,
) -> int:
    """One period after the sample is in ``meas`` and the time in W_T: sequence, law, row.

    Returns REQ_* bits: REQ_WAIT_SETPOINT (nothing done; call again once the stream has rows),
    REQ_LOG (the record holds entries), REQ_ACTIONS (the backend must be armed or disarmed)."""
    w[W_NLOG] = 0.0
    w[W_FORCE] = k[K_AREA] * (meas[M_P1] - meas[M_P2])
    if math.isnan(w[W_XC]):
        x = meas[M_POS]
        w[W_XC] = x if math.isfinite(x) else 0.0
    req = sequence_step(w, k, meas, law_z, trans, entry, log, sp_hdr, sp_data, sp_slot, now_ns, sp_row)
    if req & REQ_WAIT_SETPOINT:
        return req
    control_step(w, k, meas, row, law_k, law_z, law_out, log)
    if w[W_NLOG] > 0.0:
        req |= REQ_LOG
    if w[W_ACTIONS] != 0.0:
        req |= REQ_ACTIONS
    return req


@njit(cache=True)
def commit_row(
    row: np.ndarray,
    compute_s: float,
    hdr: np.ndarray,
    data: np.ndarray,
    wait: bool,
    now_ns: int,
    stale_ns: int,
) -> int:
    """Publish the period's row into the sample ring: 1 when pushed. ``wait`` (lockstep): 0, nothing
    pushed, when that would overwrite a row a live blocking reader (the recorder) has not read yet."""
    if wait and ring_room(hdr, now_ns, stale_ns) < 1:
        return 0
    row[I_COMPUTE] = compute_s
    ring_push(hdr, data, row)
    return 1
