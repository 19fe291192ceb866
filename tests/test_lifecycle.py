"""The supervisor's state table: codes, allowed transitions, refusals, and the document that describes it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rig.channels import CONTROL_INDEX
from rig.errors import TransitionError
from rig.supervisor.lifecycle import (
    ENTRY_ACTIONS,
    OPERATOR_TRIGGERS,
    SAFE_STATES,
    TRANSITIONS,
    TRIGGER_CODE,
    EntryAction,
    Lifecycle,
    State,
    allowed_triggers,
    entry_actions,
    entry_array,
    transition_array,
)

ALL_TRIGGERS = sorted({t for (_, t) in TRANSITIONS})
DOC = Path(__file__).resolve().parents[1] / "docs" / "lifecycle.md"


def test_state_codes_are_unique_and_round_trip():
    codes = [s.code for s in State]
    assert sorted(codes) == list(range(len(State)))
    for s in State:
        assert State.from_code(s.code) is s
        assert State.from_label(s.label) is s
    assert "state" in CONTROL_INDEX
    with pytest.raises(ValueError, match="no supervisor state has code 99"):
        State.from_code(99)
    with pytest.raises(ValueError, match="unknown supervisor state 'flying'"):
        State.from_label("flying")


def test_safe_states_are_the_de_energised_ones():
    assert SAFE_STATES == {State.OFF, State.READY, State.TRIPPED, State.ESTOPPED}
    for s in State:
        assert s.safe == (s in SAFE_STATES)
        assert not (s.safe and s.force_loop_active)


@pytest.mark.parametrize("state", list(State))
def test_estop_is_allowed_from_every_state(state):
    lc = Lifecycle(state)
    assert lc.fire("estop") == (state, State.ESTOPPED)


@pytest.mark.parametrize("state", [State.TRIPPED, State.ESTOPPED])
def test_a_trip_or_estop_needs_an_explicit_reset(state):
    lc = Lifecycle(state)
    for trigger in ("arm", "run", "resume", "stopped", "armed", "open"):
        with pytest.raises(TransitionError):
            lc.fire(trigger)
        assert lc.state is state
    assert lc.fire("reset") == (state, State.READY)


@pytest.mark.parametrize(
    ("state", "trigger"), [(s, t) for s in State for t in ALL_TRIGGERS if (s, t) not in TRANSITIONS]
)
def test_every_transition_outside_the_table_is_refused_clearly(state, trigger):
    lc = Lifecycle(state)
    with pytest.raises(TransitionError) as info:
        lc.fire(trigger)
    msg = str(info.value)
    assert lc.state is state
    assert f"'{trigger}' refused in state {state.label}" in msg
    assert "allowed from" in msg
    listed = msg.split(f"allowed from {state.label}: ", 1)[1].split(";", 1)[0].split(", ")
    allowed = list(allowed_triggers(state))
    if trigger in OPERATOR_TRIGGERS:  # an operator is told which of their buttons would work
        allowed = [t for t in allowed if t in OPERATOR_TRIGGERS]
    assert listed == (allowed or ["nothing"])


def test_unknown_trigger_is_named_as_unknown():
    with pytest.raises(TransitionError, match="'fly' is not a known trigger"):
        Lifecycle(State.READY).fire("fly")


def test_the_normal_sequence_is_allowed():
    lc = Lifecycle()
    path = ["open", "arm", "armed", "run", "hold", "resume", "complete", "stopped", "close"]
    states = [lc.fire(t)[1] for t in path]
    assert states == [
        State.READY,
        State.ARMING,
        State.ARMED,
        State.RUNNING,
        State.HOLDING,
        State.RUNNING,
        State.STOPPING,
        State.READY,
        State.OFF,
    ]


def test_nothing_leaves_ready_towards_motion_except_through_arming():
    lc = Lifecycle(State.READY)
    for trigger in ("run", "armed", "resume", "hold"):
        assert not lc.can(trigger)
    assert lc.target("arm") is State.ARMING


def test_every_state_has_a_way_out_and_is_reachable():
    reached = {State.OFF}
    frontier = [State.OFF]
    while frontier:
        s = frontier.pop()
        for (src, _), dst in TRANSITIONS.items():
            if src is s and dst not in reached:
                reached.add(dst)
                frontier.append(dst)
    assert reached == set(State)
    for s in State:
        assert any(dst is not s for (src, _), dst in TRANSITIONS.items() if src is s)


def _doc_table() -> dict[tuple[str, str], str]:
    rows = {}
    text = DOC.read_text(encoding="utf-8")
    section = text.split("## Transition table", 1)[1].split("\n## ", 1)[0]
    for line in section.splitlines():
        m = re.match(r"^\|\s*`?(\w+)`?\s*\|\s*`?(\w+)`?\s*\|\s*`?(\w+)`?\s*\|", line)
        if m and m.group(1) not in ("from",) and not set(m.group(1)) <= {"-"}:
            rows[(m.group(1), m.group(2))] = m.group(3)
    return rows


def test_docs_transition_table_matches_the_code():
    documented = _doc_table()
    code = {(s.label, t): d.label for (s, t), d in TRANSITIONS.items()}
    assert documented == code


def _doc_entry_table() -> set[tuple[str, str, str]]:
    rows = set()
    text = DOC.read_text(encoding="utf-8")
    section = text.split("## Entry actions", 1)[1].split("\n## ", 1)[0]
    for line in section.splitlines():
        m = re.match(r"^\|\s*`(\w+)`\s*\|\s*`(\w+)`\s*\|\s*`?(\w*)`?\s*\|", line)
        if m:
            rows.add((m.group(1), m.group(2), m.group(3)))
    return rows


def test_docs_entry_action_table_matches_the_code():
    code = set()
    for state, actions in ENTRY_ACTIONS.items():
        for action, after in actions:
            assert len(after) <= 1  # the document's table has one 'only after' state per row
            code.add((state.label, action.label, after[0].label if after else ""))
    assert _doc_entry_table() == code
    documented = DOC.read_text(encoding="utf-8").split("## Entry actions", 1)[1]
    for a in EntryAction:
        assert f"- `{a.label}`:" in documented


def test_compiled_tables_are_the_python_tables():
    tr, en = transition_array(), entry_array()
    for s in State:
        for t, code in TRIGGER_CODE.items():
            target = TRANSITIONS.get((s, t))
            assert tr[s.code, code] == (target.code if target is not None else -1)
        for d in State:
            bits = sum(a.bit for a in entry_actions(s, d))
            assert en[s.code, d.code] == bits


def test_every_way_into_the_safe_states_makes_the_outputs_safe():
    for (old, _), new in TRANSITIONS.items():
        if new in (State.TRIPPED, State.ESTOPPED) and old is not new:
            acts = entry_actions(old, new)
            assert EntryAction.SAFE_OUTPUTS in acts and EntryAction.DISARM_BACKEND in acts
        if new is State.READY and old is State.STOPPING:
            assert EntryAction.DISARM_BACKEND in entry_actions(old, new)
