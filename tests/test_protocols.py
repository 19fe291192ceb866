"""The segment and force-law protocols. The built-in segment kinds have every member; a third party's
segment needs five, and the optional ones are read with their defaults (rig.procedure.protocol's
``*_of`` functions). AdaptiveForceLaw is a ForceLaw whose arrays are the state the cycle shares."""

from __future__ import annotations

import numpy as np
import pytest

from rig.config import load_config
from rig.errors import ProcedureError
from rig.procedure import KINDS, Curve, Hold, Ramp, SineDisturbance, SineForce, Sweep, load
from rig.procedure.envelope import Envelope, check, check_segment
from rig.procedure.protocol import (
    Segment,
    SegmentDetails,
    Setpoint,
    acquisition_rate_Hz_of,
    description_of,
    envelope_keys_of,
    max_frequency_Hz_of,
    table_of,
)

CFG = load_config()
ENV = Envelope.from_config(CFG)


class Plain:
    """A segment with the required members only, as a test engineer might write one."""

    name = "plain"
    kind = "custom"
    duration_s = 0.5
    speed_compensation = None

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        return np.full_like(t_s, start.force_N), np.full_like(t_s, start.position_m)


def _details_members() -> set[str]:
    own = {n for n in vars(SegmentDetails) if not n.startswith("_")}
    return own | {n for n in vars(Segment) if not n.startswith("_")}


def _one_of_each() -> list[object]:
    return [
        Ramp(force_N=1000.0, duration_s=1.0),
        Hold(duration_s=1.0),
        SineDisturbance(amplitude_m=0.01, frequency_Hz=2.0, cycles=3, acquisition_rate_Hz=500),
        SineForce(amplitude_N=1000.0, frequency_Hz=5.0, cycles=3),
        Sweep(amplitude_N=1000.0, start_frequency_Hz=1.0, stop_frequency_Hz=4.0, steps=3, dwell_cycles=2),
        Curve.on(CFG, speed_km_h=100.0, radius_m=2000.0, transition_m=50.0, curve_length_m=100.0),
    ]


def test_every_builtin_kind_is_built_and_has_every_member_of_the_details():
    segs = _one_of_each()
    assert {type(s) for s in segs} == set(KINDS.values())
    members = _details_members()
    assert {"acquisition_rate_Hz", "max_frequency_Hz", "envelope_keys", "describe", "to_table"} <= members
    for seg in segs:
        missing = {m for m in members if not hasattr(seg, m)}
        assert not missing, (type(seg).__name__, missing)
        assert isinstance(seg, Segment)


def test_builtin_kinds_answer_through_the_accessors_as_they_do_directly():
    for seg in _one_of_each():
        assert acquisition_rate_Hz_of(seg) == seg.acquisition_rate_Hz
        assert max_frequency_Hz_of(seg) == seg.max_frequency_Hz
        assert envelope_keys_of(seg) == type(seg).envelope_keys
        assert description_of(seg) == seg.describe()
        assert table_of(seg) == seg.to_table()
    assert acquisition_rate_Hz_of(_one_of_each()[2]) == 500.0
    assert max_frequency_Hz_of(_one_of_each()[4]) == 4.0


def test_a_segment_with_the_five_members_gets_the_defaults():
    seg = Plain()
    assert isinstance(seg, Segment)
    assert acquisition_rate_Hz_of(seg) is None
    assert max_frequency_Hz_of(seg) == 0.0
    assert envelope_keys_of(seg) == {}
    assert description_of(seg) == ""
    assert table_of(seg) == {}
    row, warnings = check_segment(seg, Setpoint(), ENV, "<test>", "segment[0]", 0)
    assert row.acquisition_rate_Hz == ENV.control_rate_Hz  # the control rate, as the recorder logs it
    assert row.parameters == ""
    assert warnings == []


def test_a_failing_to_table_of_a_custom_segment_gives_no_parameters():
    class Broken(Plain):
        def to_table(self) -> dict:
            raise KeyError("lookup table missing")

    assert table_of(Broken()) == {}


@pytest.mark.parametrize(
    ("member", "value"),  # value as the procedure file writes it
    [
        ("acquisition_rate_Hz", "'fast'"),
        ("acquisition_rate_Hz", "0"),
        ("acquisition_rate_Hz", "float('nan')"),
        ("acquisition_rate_Hz", "True"),
        ("max_frequency_Hz", "-1.0"),
        ("max_frequency_Hz", "float('inf')"),
        ("max_frequency_Hz", "'2 Hz'"),
    ],
)
def test_a_bad_optional_member_is_refused_naming_file_path_and_value(tmp_path, member, value):
    p = tmp_path / "custom.py"
    p.write_text(
        "import numpy as np\n"
        "class Custom:\n"
        "    name = 'custom'; kind = 'custom'; duration_s = 1.0; speed_compensation = None\n"
        f"    {member} = {value}\n"
        "    def setpoints(self, t, start):\n"
        "        return np.zeros_like(t), np.zeros_like(t)\n"
        "def procedure(config):\n"
        "    return [Custom()]\n"
    )
    with pytest.raises(ProcedureError) as info:
        check(load(p, CFG), CFG)
    assert str(info.value).startswith(f"{p}: segment[0].{member} = ")
    assert "expected a finite number of Hz" in str(info.value)


def test_the_adaptive_force_law_is_a_force_law_whose_arrays_are_its_state():
    from rig.control.law import OUTPUT_NAMES, AdaptiveForceLaw
    from rig.control.protocol import ForceLaw

    law = AdaptiveForceLaw.from_config(CFG)
    assert isinstance(law, ForceLaw)
    k, z, out = law.arrays()
    returned = law.step_array(10_000.0, 0.0, 0.0, 0.0, False)
    assert returned is out and out.shape == (len(OUTPUT_NAMES),)
    assert out[0] != 0.0 and np.any(z != 0.0)  # a force error moves the valve and leaves history
    law.reset()
    assert law.arrays()[1] is z and not np.any(z)  # reset clears the state the cycle shares
