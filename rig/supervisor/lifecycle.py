"""The supervisor's states and the one table of transitions allowed between them.

Every state change goes through :meth:`Lifecycle.fire`, which looks the (state, trigger) pair
up in :data:`TRANSITIONS` and refuses anything else with a :class:`TransitionError` that names
the state, the trigger and what is allowed from there. ``docs/lifecycle.md`` describes the
same table in words; a test checks that the two agree.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from rig.errors import TransitionError


class State(Enum):
    """Supervisor states; ``code`` is what the 'state' channel of the sample stream stores."""

    OFF = (0, "backend closed, nothing commanded")
    READY = (1, "connected, depressurised: shutoff solenoid de-energised, bypass open")
    ARMING = (2, "solenoid energised, waiting for line pressures up and bypass closed")
    ARMED = (3, "force loop active at zero force command")
    RUNNING = (4, "procedure running: force command and position setpoint follow it")
    HOLDING = (5, "procedure's moving part tapered out, its mean commands held, force loop active")
    STOPPING = (6, "force command ramping to zero, then solenoid de-energised")
    TRIPPED = (7, "hydraulics off at once after a limit or interlock; needs a reset")
    ESTOPPED = (8, "emergency stop: hydraulics off at once; needs a reset")

    def __init__(self, code: int, meaning: str) -> None:
        self.code = code
        self.meaning = meaning

    @property
    def label(self) -> str:
        """Lower-case name used in events, configuration and messages."""
        return self.name.lower()

    @property
    def safe(self) -> bool:
        """True where the outputs are held in the safe state (see :data:`SAFE_STATES`)."""
        return self in SAFE_STATES

    @property
    def force_loop_active(self) -> bool:
        """True where the control law runs and the servovalve follows it."""
        return self in FORCE_LOOP_STATES

    @classmethod
    def from_code(cls, code: int) -> State:
        for s in cls:
            if s.code == code:
                return s
        raise ValueError(f"no supervisor state has code {code!r} (codes 0..{len(cls) - 1})")

    @classmethod
    def from_label(cls, label: str) -> State:
        try:
            return cls[label.upper()]
        except KeyError:
            raise ValueError(f"unknown supervisor state {label!r} (known: {', '.join(s.label for s in cls)})") from None


# Safe state: force command zero, valve command zero, shutoff solenoid de-energised (bypass opens).
SAFE_STATES: frozenset[State] = frozenset({State.OFF, State.READY, State.TRIPPED, State.ESTOPPED})
FORCE_LOOP_STATES: frozenset[State] = frozenset({State.ARMED, State.RUNNING, State.HOLDING, State.STOPPING})
# States in which the shutoff valve solenoid is commanded energised (STOPPING until it releases).
ENERGISED_STATES: frozenset[State] = frozenset(
    {State.ARMING, State.ARMED, State.RUNNING, State.HOLDING, State.STOPPING}
)

# Triggers an operator may send (the others are fired by the supervisor itself).
OPERATOR_TRIGGERS: tuple[str, ...] = ("arm", "run", "hold", "resume", "stop", "disarm", "reset", "estop")

S = State
_ALL = tuple(State)
_LIVE = (S.READY, S.ARMING, S.ARMED, S.RUNNING, S.HOLDING, S.STOPPING)

# (state, trigger) -> next state. Nothing else is allowed.
TRANSITIONS: dict[tuple[State, str], State] = {
    (S.OFF, "open"): S.READY,
    (S.READY, "close"): S.OFF,
    (S.TRIPPED, "close"): S.OFF,
    (S.ESTOPPED, "close"): S.OFF,
    (S.READY, "arm"): S.ARMING,
    (S.ARMING, "armed"): S.ARMED,
    (S.ARMING, "disarm"): S.STOPPING,
    (S.ARMING, "stop"): S.STOPPING,
    (S.ARMED, "run"): S.RUNNING,
    (S.ARMED, "disarm"): S.STOPPING,
    (S.ARMED, "stop"): S.STOPPING,
    (S.RUNNING, "hold"): S.HOLDING,
    (S.HOLDING, "resume"): S.RUNNING,
    (S.RUNNING, "stop"): S.STOPPING,
    (S.HOLDING, "stop"): S.STOPPING,
    (S.RUNNING, "complete"): S.STOPPING,
    (S.HOLDING, "complete"): S.STOPPING,
    (S.STOPPING, "stopped"): S.READY,
    (S.TRIPPED, "reset"): S.READY,
    (S.ESTOPPED, "reset"): S.READY,
    **{(s, "trip"): S.TRIPPED for s in (*_LIVE, S.TRIPPED)},
    (S.ESTOPPED, "trip"): S.ESTOPPED,  # an emergency stop stays one; the limit is still recorded
    **{(s, "estop"): S.ESTOPPED for s in _ALL},
}


def allowed_triggers(state: State) -> tuple[str, ...]:
    """Triggers the table accepts in ``state``, in table order."""
    return tuple(t for (s, t) in TRANSITIONS if s is state)


class Lifecycle:
    """The current state and the only way to change it."""

    def __init__(self, state: State = State.OFF) -> None:
        self.state = state

    def can(self, trigger: str) -> bool:
        return (self.state, trigger) in TRANSITIONS

    def target(self, trigger: str) -> State:
        """The state ``trigger`` would lead to, or TransitionError with what is allowed instead."""
        try:
            return TRANSITIONS[(self.state, trigger)]
        except KeyError:
            allowed = allowed_triggers(self.state)
            if trigger in OPERATOR_TRIGGERS:  # an operator is told only about the buttons they have
                allowed = tuple(t for t in allowed if t in OPERATOR_TRIGGERS)
            from_states = sorted({s.label for (s, t) in TRANSITIONS if t == trigger})
            where = (
                f"; '{trigger}' is allowed from: {', '.join(from_states)}"
                if from_states
                else f"; '{trigger}' is not a known trigger"
            )
            raise TransitionError(
                f"'{trigger}' refused in state {self.state.label}: allowed from {self.state.label}: "
                f"{', '.join(allowed) or 'nothing'}{where}"
            ) from None

    def fire(self, trigger: str) -> tuple[State, State]:
        """Apply ``trigger``; returns (old, new). Raises TransitionError if the table forbids it."""
        new = self.target(trigger)
        old, self.state = self.state, new
        return old, new


# --- entry actions --------------------------------------------------------------------------------
# What entering a state does to the outputs, beside the transition table: one table, applied by one
# piece of compiled code (rig.supervisor.kernel.apply_transition) whoever fires the trigger: the
# cycle's own sequences, a limit, an operator command. docs/lifecycle.md describes it; a test checks
# the two agree.


class EntryAction(Enum):
    """One thing entering a state does; ``bit`` is its flag in the compiled entry table."""

    SAFE_OUTPUTS = (1, "force command 0, valve 0, solenoid de-energised, force law reset")
    ENERGISE = (2, "solenoid energised, force command 0, valve 0, force law reset")
    ZERO_FORCE = (4, "force command 0, force law reset (the loop closes at zero force)")
    RAMP_IN = (8, "the procedure's force command is followed through the start rate limiter")
    BEGIN_STOP = (16, "force command ramps to zero, settles, then the solenoid is de-energised")
    ARM_BACKEND = (32, "the backend's outputs are enabled before this cycle's command")
    DISARM_BACKEND = (64, "the backend's outputs are disabled after this cycle's command")
    TAPER_OUT = (
        128,
        "the moving part of the setpoints tapers to zero and the procedure slows to a halt; the mean held",
    )
    TAPER_IN = (256, "the moving part tapers back in and the procedure speeds up again from where it halted")

    def __init__(self, bit: int, meaning: str) -> None:
        self.bit = bit
        self.meaning = meaning

    @property
    def label(self) -> str:
        return self.name.lower()


A = EntryAction
# new state -> (action, the previous states it applies after; empty: any)
ENTRY_ACTIONS: dict[State, tuple[tuple[EntryAction, tuple[State, ...]], ...]] = {
    S.OFF: ((A.SAFE_OUTPUTS, ()), (A.DISARM_BACKEND, (S.STOPPING,))),
    S.READY: ((A.SAFE_OUTPUTS, ()), (A.DISARM_BACKEND, (S.STOPPING,))),
    S.ARMING: ((A.ARM_BACKEND, ()), (A.ENERGISE, ())),
    S.ARMED: ((A.ZERO_FORCE, ()),),
    S.RUNNING: ((A.RAMP_IN, (S.ARMED,)), (A.TAPER_IN, (S.HOLDING,))),
    S.HOLDING: ((A.TAPER_OUT, (S.RUNNING,)),),
    S.STOPPING: ((A.BEGIN_STOP, ()), (A.TAPER_OUT, (S.RUNNING,)), (A.TAPER_OUT, (S.HOLDING,))),
    S.TRIPPED: ((A.SAFE_OUTPUTS, ()), (A.DISARM_BACKEND, ())),
    S.ESTOPPED: ((A.SAFE_OUTPUTS, ()), (A.DISARM_BACKEND, ())),
}

# Every trigger, in a fixed order: its index is its code in the compiled transition table.
TRIGGERS: tuple[str, ...] = tuple(dict.fromkeys(t for (_, t) in TRANSITIONS))
TRIGGER_CODE: dict[str, int] = {t: i for i, t in enumerate(TRIGGERS)}


def entry_actions(old: State, new: State) -> tuple[EntryAction, ...]:
    """The actions entering ``new`` from ``old`` takes, in table order (none for a self-transition)."""
    if old is new:
        return ()
    return tuple(a for a, after in ENTRY_ACTIONS[new] if not after or old in after)


def transition_array() -> np.ndarray:
    """TRANSITIONS as int64[state code, trigger code] -> next state code, -1 where refused."""
    table = np.full((len(State), len(TRIGGERS)), -1, dtype=np.int64)
    for (s, t), d in TRANSITIONS.items():
        table[s.code, TRIGGER_CODE[t]] = d.code
    return table


def entry_array() -> np.ndarray:
    """ENTRY_ACTIONS as int64[old code, new code] -> bit mask of EntryAction bits."""
    table = np.zeros((len(State), len(State)), dtype=np.int64)
    for old in State:
        for new in State:
            for a in entry_actions(old, new):
                table[old.code, new.code] |= a.bit
    return table
