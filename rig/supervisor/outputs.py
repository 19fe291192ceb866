"""The cycle's state as named slots of flat arrays: outputs, sequence timers, run statistics, settings.

The compiled cycle (rig.supervisor.kernel) works on these arrays only, so a cycle creates no Python
object; the Python side reads and sets them by name through :class:`Outputs`. Layouts:

  workspace   W_*  what the cycle carries from one period to the next (outputs first)
  settings    K_*  the [supervisor] and rig numbers the cycle needs, fixed for a loop's life
  measurement M_*  one sample in rig.backend.SAMPLE_FIELDS order
  command     C_*  one command in rig.backend.COMMAND_FIELDS order
  setpoint    SP_* one row of the setpoint stream a procedure feeds the cycle
  record      L_*  one entry of the record of what the cycle did on its own (transitions, releases),
                   which the Python side turns into events after the cycle
"""

from __future__ import annotations

import math

import numpy as np

# --- workspace ----------------------------------------------------------------------------------
W_FC = 0  # force command applied, N
W_XC = 1  # driving-actuator position setpoint, m (NaN until the first sample)
W_VALVE = 2  # valve command sent, -1..1
W_SOL = 3  # shutoff solenoid commanded energised, 0/1
W_COMP = 4  # speed compensation on, 0/1
W_T = 5  # run time of this cycle, s
W_CYCLE = 6  # cycles since the loop opened
W_STATE = 7  # supervisor state code (rig.supervisor.lifecycle.State.code)
W_STATE_T = 8  # time the state was entered, s
W_RAMP_IN = 9  # 1 while the force command ramps in at a run's start
W_PHASE = 10  # stopping phase: PHASE_*
W_PHASE_T = 11  # time the phase began, s
W_ACTIONS = 12  # bit mask of EntryAction bits taken this cycle that the Python side must carry out
W_AUTORUN = 13  # 1: a run is waiting for 'armed' (the cycle fires 'run' itself)
W_SP_END = 14  # 1 once the setpoint stream's end row has been read
W_SEG = 15  # index of the running segment (-1 before the first)
W_SEG_N = 16  # cycles of the running segment with a finite force error
W_SEG_SQ = 17  # sum of squared force errors over them, N^2
W_SEG_MAX = 18  # largest |force error| over them, N
W_SEG_K = 19  # cycles of the running segment so far
W_STARVED = 20  # cycles run without a fresh setpoint while running (the stream fell behind)
W_FORCE = 21  # this cycle's force feedback A (p1 - p2), N
W_TARGET = 22  # this cycle's procedure force setpoint, N
W_NLOG = 23  # entries in the record this cycle
W_WAIT_SP = 24  # 1: the cycle waits for setpoints rather than hold the last one (lockstep)
W_RUN_CYCLES = 25  # cycles since the run began
W_PERIOD = 26  # this cycle's measured period, s
W_LATENESS = 27  # this cycle's lateness, s
W_SEG_LAST = 28  # 1: this cycle's setpoint was its segment's last; the segment ends with this cycle
W_RUN = 29  # number of the run in progress (rows of another run's stream are skipped)
# hold and resume taper (rig.supervisor.kernel): the moving part of the setpoints is scaled by a gain
# that tapers 1 -> 0 on hold and 0 -> 1 on resume, and the stream's rows are read at that rate
W_TG = 30  # taper gain (and rows read per cycle): 1 running, 0 held
W_TDIR = 31  # taper in progress: -1 out (hold), +1 in (resume), 0 none
W_TS = 32  # time into the taper in progress, s
W_TT = 33  # duration of the taper in progress, s
W_U = 34  # where the cycle reads between the last two rows (0: the older, 1: the newer)
W_A_FM = 35  # the older row: mean force, moving force, mean position, moving position
W_A_FO = 36
W_A_XM = 37
W_A_XO = 38
W_B_FM = 39  # the newer row, the same four
W_B_FO = 40
W_B_XM = 41
W_B_XO = 42
W_B_TAPER = 43  # the newer row's hold taper, s
W_TAPER_END_T = 44  # time the last hold taper ended, s (NaN while one runs or none has)
W_HAVE_ROW = 45  # 1 once the run has read a row (before: the rows are taken from W_TARGET, W_XC)
N_WORKSPACE = 48

# --- settings -----------------------------------------------------------------------------------
K_PERIOD = 0  # control period, s
K_AREA = 1  # actuator area A, m^2
K_FMAX = 2  # largest force command, N
K_VLIM = 3  # valve command limit
K_RAMP_STEP = 4  # force ramp-in per cycle, N
K_DISARM_STEP = 5  # stop ramp per cycle, N
K_SETTLE_S = 6  # time at zero force before de-energising, s
K_DISARM_TIMEOUT_S = 7  # time allowed for bypass open and supply down, s
K_SAFE_SUPPLY_PA = 8  # supply pressure counting as depressurised, Pa
K_HOLD_TIMEOUT_S = 9  # a hold longer than this stops (0: never), s
K_ARM_TIMEOUT_S = 10  # time allowed to arm, s
K_ARM_LINE_PA = 11  # line pressure needed to arm, Pa
K_ARM_SUPPLY_PA = 12  # supply port pressure needed to arm, Pa
N_SETTINGS = 16

# --- measurement (rig.backend.SAMPLE_FIELDS) and command (rig.backend.COMMAND_FIELDS) ------------
M_SEQ, M_T, M_P1, M_P2, M_VEL, M_POS, M_PS, M_VALVE, M_SOL, M_BYPASS, M_STATUS = range(11)
N_MEASUREMENT = 11
C_SEQ, C_VALVE, C_SOL, C_XC = range(4)
N_COMMAND = 4

# --- setpoint rows ------------------------------------------------------------------------------
SP_SEG = 0  # segment index (a new index starts a segment)
SP_FC = 1  # mean part of the force command, N (what a hold keeps)
SP_XC = 2  # mean part of the position setpoint, m (what a hold keeps)
SP_COMP = 3  # speed compensation for this row: 1 on, 0 off, NaN leave as it is
SP_FLAGS = 4  # SPF_* bits
SP_RUN = 5  # number of the run the row belongs to
SP_FC_MOVING = 6  # moving part of the force command (oscillation, sweep), N: commanded SP_FC + SP_FC_MOVING
SP_XC_MOVING = 7  # moving part of the position setpoint (disturbance), m: commanded SP_XC + SP_XC_MOVING
SP_TAPER = 8  # how long a hold's taper takes in this row's segment, s
SP_WIDTH = 10
SPF_END = 1  # the procedure has ended: no setpoint in this row
SPF_LAST = 2  # the last row of its segment
SPF_ERROR = 4  # the procedure failed here: stop (the front end said why)

# --- stopping phases ----------------------------------------------------------------------------
PHASE_NONE, PHASE_RAMP, PHASE_SETTLE, PHASE_RELEASE = 0, 1, 2, 3

# --- the record of what the cycle did by itself (a few entries per cycle at most) ---------------
L_KIND, L_OLD, L_NEW, L_TRIGGER, L_V1, L_V2, L_V3, L_V4 = range(8)
LOG_WIDTH = 8
LOG_ROWS = 16
LOG_TRANSITION = 1  # a sequence fired a trigger: old, new, trigger, reason (L_V1) and figures
LOG_RELEASE = 2  # the stop sequence de-energised the shutoff valve
LOG_SEGMENT = 3  # a segment began (L_V1 index, L_V2 -1) or ended (L_V1 index, L_V2 cycles, L_V3 rms, L_V4 max error)
LOG_REFUSED = 4  # a sequence's trigger was refused by the table (a bug: on record, nothing changed)

# reasons of LOG_TRANSITION (L_V1); the figures follow in L_V2.. (see rig.supervisor.cycle)
R_ARMED = 1  # L_V2 time to arm s, L_V3 p1 Pa, L_V4 p2 Pa
R_ARM_TIMEOUT = 2  # L_V2 supply Pa, L_V3 p1 Pa, L_V4 p2 Pa (bypass in the sample)
R_COMPLETE = 3
R_STOPPED = 4  # L_V2 supply Pa
R_SHUTOFF_RESPONSE = 5  # L_V2 supply Pa
R_BYPASS_RESPONSE = 6
R_HOLD_TIMEOUT = 7
R_AUTORUN = 8
R_PROCEDURE_ERROR = 9

# --- what the cycle asks of the Python side --------------------------------------------------------
REQ_LOG = 1  # read the record (events, run bookkeeping)
REQ_WAIT_SETPOINT = 2  # nothing was done: wait for the setpoint stream, then run the cycle again
REQ_ACTIONS = 4  # W_ACTIONS holds entry actions with I/O to carry out (arm or disarm the backend)


def new_workspace() -> np.ndarray:
    w = np.zeros(N_WORKSPACE)
    w[W_XC] = math.nan
    w[W_SEG] = -1.0
    w[W_TG] = 1.0
    w[W_U] = 1.0
    w[W_TAPER_END_T] = math.nan
    return w


class Outputs:
    """The outputs record (force command, position setpoint, valve, solenoid, compensation) and the
    cycle's sequence state, as attributes over the workspace array the compiled cycle works on."""

    __slots__ = ("w",)

    def __init__(self, w: np.ndarray) -> None:
        self.w = w

    @property
    def force_command_N(self) -> float:
        return float(self.w[W_FC])

    @property
    def position_setpoint_m(self) -> float:
        return float(self.w[W_XC])

    @property
    def valve_command(self) -> float:
        return float(self.w[W_VALVE])

    @property
    def solenoid(self) -> bool:
        return bool(self.w[W_SOL])

    @property
    def compensation(self) -> bool:
        return bool(self.w[W_COMP])

    @compensation.setter
    def compensation(self, on: bool) -> None:
        self.w[W_COMP] = 1.0 if on else 0.0

    @property
    def time_s(self) -> float:
        return float(self.w[W_T])

    @property
    def cycle(self) -> int:
        return int(self.w[W_CYCLE])

    @property
    def state_code(self) -> int:
        return int(self.w[W_STATE])

    @property
    def state_time_s(self) -> float:
        return float(self.w[W_STATE_T])
