"""The limit detectors of one cycle as one compiled kernel over preallocated arrays.

:class:`rig.supervisor.limits.LimitChecker` lays every detector out as a row of two parameter
arrays (``ipar`` integers, ``fpar`` floats) and two state arrays (``istate``, ``fstate``), the
oscillation detectors' windows in one flat ``buf``; :func:`check_kernel` checks them all on a
cycle's row, writes the indices of those that fired into ``fired`` and returns how many. It
allocates nothing and calls no numpy function, so a cycle costs the same whatever fires; the
``Firing`` objects are built in Python only on the cycles where something fired. The column
names below are the layout; the semantics are the module docstring of rig.supervisor.limits.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rig.channels import CONTROL_INDEX

_FC = CONTROL_INDEX["force_command"]  # the force error F_c - F is read from these (compile-time constants)
_F = CONTROL_INDEX["force"]

# detector kinds as codes (rig.supervisor.limits.KINDS order)
K_LEVEL, K_VALIDITY, K_STALE, K_TRACKING, K_OVERRUN, K_STATUS, K_OSCILLATION = range(7)

# ipar: integer parameters per detector
I_CH = 0  # index into the row; n_channels means force_command - force
I_KIND = 1
I_PERSIST = 2  # persistence_cycles
I_STUCK = 3  # stuck_cycles (0: off)
I_MASK = 4  # status_mask
I_STATES = 5  # bit s set: checked in the state of code s
I_NAN = 6  # 1: NaN violates (validity)
I_UNCHANGED = 7  # 1: an unchanged value violates (stale)
I_RING = 8  # oscillation: offset of its ring in buf
I_PART = 9  # oscillation: samples per section
I_SECTIONS = 10  # oscillation: sections of the window
I_SUMS = 11  # oscillation: offset of its section sums in buf
I_WARM = 12  # oscillation: cycles the restarted filter settles (from the band)
I_WATCH = 13  # oscillation: 1 if the band lies below 0.9 x Nyquist
N_IPAR = 14

# fpar: float parameters per detector
F_LOW = 0
F_HIGH = 1
F_ABS = 2  # abs_max (oscillation: the rms threshold)
F_STEP = 3  # max_step
F_SOS = 4  # oscillation: b0, b1, b2, a1, a2 of section 0, then of section 1 (10 values)
F_ZI = 14  # oscillation: unit steady state s1, s2 of section 0, then of section 1 (4 values)
N_FPAR = 18
N_SECTIONS_SOS = 2  # a 4th-order Butterworth high-pass

# istate: integer state per detector
S_BIG = 0  # last change beyond max_step
S_SAME = 1  # cycles unchanged while checked
S_COUNT = 2  # consecutive violating cycles
S_POS = 3  # oscillation: next write position in the ring
S_WARM = 4  # oscillation: settling cycles left
S_FRESH = 5  # oscillation: 1 = start the filter from the next finite value
N_ISTATE = 6

# fstate: float state per detector
S_PREV = 0  # last value
S_DELTA = 1  # last change
S_DELTA_BEFORE = 2  # the change before it (a spike's message)
S_VALUE = 3  # last value as checked (oscillation: the least section rms)
S_FILTER = 4  # oscillation: s1, s2 of section 0, then of section 1
N_FSTATE = 8


@njit(cache=True)
def restart_oscillation(j, ipar, istate, buf):
    """Empty detector j's window; its filter starts again from the next finite value."""
    ring, part, sections, sums = ipar[j, I_RING], ipar[j, I_PART], ipar[j, I_SECTIONS], ipar[j, I_SUMS]
    for k in range(part * sections + 1):
        buf[ring + k] = 0.0
    for k in range(sections):
        buf[sums + k] = 0.0
    istate[j, S_POS] = 0
    istate[j, S_FRESH] = 1


@njit(cache=True)
def _oscillation_step(j, x, ipar, fpar, istate, fstate, buf):
    """One cycle of detector j's high-pass and window: the least section rms (0 while settling)."""
    if ipar[j, I_WATCH] == 0:
        return 0.0
    if not math.isfinite(x):
        restart_oscillation(j, ipar, istate, buf)
        return 0.0
    if istate[j, S_FRESH] != 0:
        for k in range(2 * N_SECTIONS_SOS):
            fstate[j, S_FILTER + k] = fpar[j, F_ZI + k] * x
        istate[j, S_WARM] = ipar[j, I_WARM]
        istate[j, S_FRESH] = 0
    y = x
    for k in range(N_SECTIONS_SOS):
        c = F_SOS + 5 * k
        s = S_FILTER + 2 * k
        s1 = fstate[j, s]
        s2 = fstate[j, s + 1]
        out = fpar[j, c] * y + s1
        fstate[j, s] = fpar[j, c + 1] * y - fpar[j, c + 3] * out + s2
        fstate[j, s + 1] = fpar[j, c + 2] * y - fpar[j, c + 4] * out
        y = out
    if istate[j, S_WARM] > 0:
        istate[j, S_WARM] -= 1
        return 0.0
    ring, part, sections, sums = ipar[j, I_RING], ipar[j, I_PART], ipar[j, I_SECTIONS], ipar[j, I_SUMS]
    n = part * sections + 1
    pos = istate[j, S_POS]
    buf[ring + pos] = y
    # section i holds the samples pos - i*part - (part - 1) .. pos - i*part: each slides by one
    for i in range(sections):
        enter = buf[ring + (pos - i * part) % n]
        leave = buf[ring + (pos - (i + 1) * part) % n]
        buf[sums + i] += enter * enter - leave * leave
    pos = (pos + 1) % n
    istate[j, S_POS] = pos
    if pos == 0:  # once per window: the sums again from the ring, no drift from the running sums
        for i in range(sections):
            acc = 0.0
            for k in range(part):
                v = buf[ring + (n - 1 - i * part - k) % n]
                acc += v * v
            buf[sums + i] = acc
    least = buf[sums]
    for i in range(1, sections):
        if buf[sums + i] < least:
            least = buf[sums + i]
    return math.sqrt(max(least, 0.0) / part)


@njit(cache=True)
def check_kernel(row, state_code, status, ipar, fpar, istate, fstate, buf, fired):
    """Check every detector on ``row`` in the supervisor state of code ``state_code`` with the
    backend's ``status`` bits; the indices of the detectors that fired go to ``fired``; returns
    how many fired (each fires on the cycle its violation reaches its persistence)."""
    n_ch = row.shape[0]
    n_fired = 0
    bit = np.int64(1) << state_code
    for j in range(ipar.shape[0]):
        ch = ipar[j, I_CH]
        v = row[_FC] - row[_F] if ch == n_ch else row[ch]
        prev = fstate[j, S_PREV]
        delta = v - prev
        delta_before = fstate[j, S_DELTA]
        active = (ipar[j, I_STATES] & bit) != 0
        # comparisons with NaN are false, as numpy's are
        viol = v < fpar[j, F_LOW] or v > fpar[j, F_HIGH] or abs(v) > fpar[j, F_ABS]
        big = abs(delta) > fpar[j, F_STEP]
        if big and istate[j, S_BIG] != 0 and delta * delta_before < 0.0:
            viol = True  # out and back: a spike
        istate[j, S_BIG] = 1 if big else 0
        fstate[j, S_DELTA_BEFORE] = delta_before
        fstate[j, S_DELTA] = delta
        same = v == prev
        istate[j, S_SAME] = istate[j, S_SAME] + 1 if same and active else 0
        if ipar[j, I_NAN] != 0 and math.isnan(v):
            viol = True
        if ipar[j, I_UNCHANGED] != 0 and same:
            viol = True
        if ipar[j, I_STUCK] > 0 and istate[j, S_SAME] >= ipar[j, I_STUCK]:
            viol = True
        if (ipar[j, I_MASK] & status) != 0:
            viol = True
        value = v
        if ipar[j, I_KIND] == K_OSCILLATION:
            value = _oscillation_step(j, v, ipar, fpar, istate, fstate, buf)
            viol = value > fpar[j, F_ABS]
        fstate[j, S_PREV] = v
        fstate[j, S_VALUE] = value
        if viol and active:
            istate[j, S_COUNT] += 1
        else:
            istate[j, S_COUNT] = 0
        if istate[j, S_COUNT] == ipar[j, I_PERSIST]:
            fired[n_fired] = j
            n_fired += 1
    return n_fired
