"""Property tests: no generated procedure or campaign file crashes the parser or the check.

Whatever the text, ``loads`` and ``check`` either accept it or raise ProcedureError with the
uniform ``<file>: <key path> = <value>: <reason>`` message; nothing else escapes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.config import load_config
from rig.errors import ProcedureError
from rig.procedure import Envelope, check, loads
from rig.procedure.schema import input_fields
from rig.procedure.segments import KINDS

CFG = load_config()
# a short duration ceiling keeps each example cheap; the limit itself is tested elsewhere
ENV = Envelope.from_config(CFG, max_test_duration_s=120.0)
MESSAGE = re.compile(r"^t\.toml: .+ = .+: .+", re.DOTALL)


# --- a tiny TOML writer (tomli_w is not a dependency): inline tables and arrays only -------------


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _str(k)


def _str(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(data: dict[str, Any]) -> str:
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in data.items())


# --- strategies --------------------------------------------------------------------------------

FIELD_NAMES = sorted({f.name for cls in KINDS.values() for f in input_fields(cls)} | {"kind"})
KIND_NAMES = [*KINDS, "jump", ""]
scalars = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=1e-3, max_value=50.0),  # plausible magnitudes, so some files pass
    st.booleans(),
    st.sampled_from(KIND_NAMES + ["log", "linear", "stepped", "swept", "cosine", "$force_N", "$x"]),
    st.text(max_size=8),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=6,
)


@st.composite
def segment_tables(draw: st.DrawFn) -> dict[str, Any]:
    kind = draw(st.sampled_from(KIND_NAMES))
    cls = KINDS.get(kind)
    names = [f.name for f in input_fields(cls)] if cls else FIELD_NAMES
    keys = draw(st.lists(st.sampled_from(names + FIELD_NAMES + ["bogus"]), max_size=8, unique=True))
    table: dict[str, Any] = {"kind": kind} if draw(st.integers(0, 5)) else {}
    for k in keys:
        table[k] = draw(values)
    return table


rarely = st.sampled_from([False, False, False, False, True])
PLAUSIBLE: dict[str, st.SearchStrategy[Any]] = {
    "force_N": st.floats(-90000, 90000),
    "duration_s": st.floats(0.0005, 20),
    "position_m": st.floats(-0.15, 0.15),
    "amplitude_m": st.floats(1e-4, 0.15),
    "frequency_Hz": st.floats(0.05, 150),
    "cycles": st.floats(0.5, 20),
    "taper_cycles": st.floats(0, 3),
    "amplitude_N": st.floats(1, 80000),
    "mean_N": st.floats(-80000, 80000),
    "start_frequency_Hz": st.floats(0.1, 150),
    "stop_frequency_Hz": st.floats(0.1, 150),
    "steps": st.integers(2, 12),
    "dwell_cycles": st.integers(1, 6),
    "min_dwell_s": st.floats(0, 0.5),
    "speed_km_h": st.floats(10, 400),
    "radius_m": st.floats(100, 5000),
    "transition_m": st.floats(1, 300),
    "curve_length_m": st.floats(0, 500),
    "cant_m": st.floats(0, 0.25),
    "speed_compensation": st.booleans(),
    "acquisition_rate_Hz": st.sampled_from([1000, 500, 300, 2000]),
    "shape": st.sampled_from(["linear", "cosine"]),
    "spacing": st.sampled_from(["log", "linear"]),
    "mode": st.sampled_from(["stepped", "swept"]),
    "name": st.text(max_size=6),
    "direction": st.sampled_from(["positive", "negative"]),
}


@st.composite
def plausible_segments(draw: st.DrawFn) -> dict[str, Any]:
    """Mostly valid segments, so that the envelope check is exercised, not only the schema."""
    kind = draw(st.sampled_from(sorted(KINDS)))
    table: dict[str, Any] = {"kind": kind}
    for f in input_fields(KINDS[kind]):
        required = f.name not in ("name",) and f.default is dataclasses.MISSING
        if f.name in PLAUSIBLE and (required or draw(st.integers(0, 3)) == 0):
            table[f.name] = draw(PLAUSIBLE[f.name])
    if draw(rarely):
        table[draw(st.sampled_from(FIELD_NAMES))] = draw(values)
    return table


@st.composite
def procedure_dicts(draw: st.DrawFn) -> dict[str, Any]:
    data: dict[str, Any] = {}
    if draw(st.booleans()):
        head = draw(
            st.fixed_dictionaries(
                {},
                optional={
                    "name": st.text(max_size=6),
                    "description": st.text(max_size=6),
                    "acquisition_rate_Hz": PLAUSIBLE["acquisition_rate_Hz"],
                    "speed_compensation": st.booleans(),
                },
            )
        )
        if draw(rarely):
            head[
                draw(
                    st.sampled_from(
                        ["name", "description", "acquisition_rate_Hz", "speed_compensation", "parameters", "extra"]
                    )
                )
            ] = draw(values)
        if draw(st.booleans()):
            head["parameters"] = {"force_N": draw(scalars)}
        data["procedure"] = head
    data["segment"] = draw(
        st.lists(
            st.one_of(segment_tables(), plausible_segments(), plausible_segments()),
            min_size=0 if draw(rarely) else 1,
            max_size=4,
        )
    )
    if draw(st.booleans()):
        data["acceptance"] = draw(
            st.lists(
                st.dictionaries(
                    st.sampled_from(["segment", "max_residual_force_N", "max_rms_force_error_N", "settle_s", "x"]),
                    values,
                    max_size=3,
                ),
                max_size=2,
            )
        )
    if draw(rarely):
        data[draw(st.text(max_size=5))] = draw(values)
    return data


@st.composite
def campaign_dicts(draw: st.DrawFn) -> dict[str, Any]:
    tests = []
    for _ in range(draw(st.integers(0, 3))):
        t: dict[str, Any] = {}
        if draw(st.booleans()):
            t["name"] = draw(st.sampled_from(["a", "b-{F}", "{F:g}-{f}", "{0}", "{F:q}", "c"]))
        t["segment"] = draw(st.lists(st.one_of(segment_tables(), plausible_segments()), max_size=2))
        if draw(st.booleans()):
            t["grid"] = draw(
                st.dictionaries(st.sampled_from(["F", "f", "force_N", "$"]), st.lists(scalars, max_size=3), max_size=2)
            )
        if draw(st.booleans()):
            t["exclude"] = draw(
                st.lists(st.dictionaries(st.sampled_from(["F", "f", "z"]), scalars, max_size=2), max_size=2)
            )
        if draw(st.integers(0, 4)) == 0:
            t["procedure"] = draw(st.sampled_from(["nope.toml", "x.py", ""]))
        tests.append(t)
    data: dict[str, Any] = {
        "campaign": draw(st.dictionaries(st.sampled_from(["name", "operator", "x"]), values, max_size=2))
    }
    if tests or draw(st.booleans()):
        data["test"] = tests
    return data


def accepted_or_refused(text: str) -> None:
    try:
        target = loads(text, "t.toml", CFG, base_dir="/nonexistent")
        check(target, CFG, ENV)
    except ProcedureError as exc:
        assert MESSAGE.match(str(exc)), str(exc)


EXAMPLES = int(os.environ.get("RIG_HYPOTHESIS_EXAMPLES", "150"))  # raise it for a longer hunt
COMMON = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@COMMON
@given(st.text(max_size=300))
def test_random_text_never_crashes(text: str) -> None:
    accepted_or_refused(text)


TOMLISH = st.lists(
    st.sampled_from(
        [
            "[[segment]]\n",
            "[procedure]\n",
            "[[acceptance]]\n",
            "[campaign]\n",
            "[[test]]\n",
            "[[test.segment]]\n",
            "[test.grid]\n",
            'kind = "ramp"\n',
            'kind = "sine_disturbance"\n',
            'kind = "sweep"\n',
            "force_N = 1e5\n",
            "duration_s = 1\n",
            "amplitude_m = 0.01\n",
            "frequency_Hz = nan\n",
            "cycles = 3\n",
            "x = [1, 2\n",
            'force_N = "$force_N"\n',
            "F = [1, 2]\n",
            "= 3\n",
            "duration_s = -0\n",
            "steps = 99999999999999999999\n",
        ]
    ),
    max_size=14,
).map("".join)


@COMMON
@given(TOMLISH)
def test_tomlish_fragments_never_crash(text: str) -> None:
    accepted_or_refused(text)


@COMMON
@given(procedure_dicts())
def test_structured_procedures_never_crash(data: dict[str, Any]) -> None:
    text = dumps(data)
    parsed = tomllib.loads(text)  # the writer is faithful, so the parser sees what was drawn
    assert set(parsed) == set(data)
    accepted_or_refused(text)


@COMMON
@given(campaign_dicts())
def test_structured_campaigns_never_crash(data: dict[str, Any]) -> None:
    accepted_or_refused(dumps(data))


def test_writer_round_trips() -> None:
    data = {
        "procedure": {"name": 'a "b"\n', "parameters": {"x": 1.5}},
        "segment": [{"kind": "hold", "duration_s": 1e-3}, {"kind": "ramp", "force_N": -2, "duration_s": 3.0}],
    }
    assert tomllib.loads(dumps(data)) == data
    accepted_or_refused(dumps(data))
