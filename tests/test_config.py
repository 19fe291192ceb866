"""The rig configuration: complete files load; bad ones are refused with file, key, value and range."""

from __future__ import annotations

import json
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.config import default_config_text, load_config, parse_config, schema_rows
from rig.errors import ConfigError


def _edit(key: str, value: str) -> str:
    """The default text with one `key = ...` line in its table replaced."""
    table, name = key.split(".")
    text = default_config_text()
    start = text.index(f"[{table}]")
    end = text.find("\n[", start + 1)
    end = len(text) if end < 0 else end
    block = text[start:end]
    new_block, n = re.subn(rf"(?m)^{re.escape(name)} = .*$", lambda _m: f"{name} = {value}", block)
    assert n == 1, key
    return text[:start] + new_block + text[end:]


def test_default_configuration_loads(cfg):
    assert cfg.actuator.area_m2 > 0
    assert cfg.rig.mode == "rig"


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        (
            "actuator.dead_volume_per_line_m3",
            "-1e-4",
            "demo.toml: actuator.dead_volume_per_line_m3 = -0.0001: allowed > 0 m^3 and <= 1 m^3",
        ),
        ("actuator.area_m2", "0.0", "demo.toml: actuator.area_m2 = 0.0: allowed > 0 m^2 and <= 1 m^2"),
        (
            "servovalve.natural_frequency_Hz",
            "nan",
            "demo.toml: servovalve.natural_frequency_Hz = nan: expected a finite number",
        ),
        ("actuator.area_m2", '"big"', "demo.toml: actuator.area_m2 = 'big': expected a number (m^2)"),
        ("rig.mode", '"train"', "demo.toml: rig.mode = 'train': expected one of rig, vehicle"),
        ("sensors.adc_bits", "16.5", "demo.toml: sensors.adc_bits = 16.5: expected an integer"),
        ("control.x_load_coefficient", "1.5", "demo.toml: control.x_load_coefficient = 1.5: allowed >= 0 and <= 1"),
    ],
)
def test_out_of_range_and_mistyped_values_are_refused(key, value, message):
    with pytest.raises(ConfigError) as err:
        parse_config(_edit(key, value), source="demo.toml")
    assert str(err.value) == message


def test_unknown_key_is_refused():
    text = default_config_text().replace("[actuator]\n", "[actuator]\narea_mm2 = 2800.0\n")
    with pytest.raises(ConfigError, match=r"^demo.toml: actuator.area_mm2 = 2800.0: unknown key \(known: "):
        parse_config(text, source="demo.toml")


def test_missing_key_is_refused():
    text = re.sub(r"(?m)^bulk_modulus_Pa = .*\n", "", default_config_text())
    with pytest.raises(ConfigError, match=r"^demo.toml: hydraulics.bulk_modulus_Pa: missing \(Effective fluid"):
        parse_config(text, source="demo.toml")


def test_missing_table_and_unknown_table_are_refused():
    text = default_config_text()
    start = text.index("[shutoff_valve]")
    end = text.index("\n[", start + 1)
    with pytest.raises(ConfigError, match=r"^x.toml: \[shutoff_valve\]: missing table"):
        parse_config(text[:start] + text[end + 1 :], source="x.toml")
    with pytest.raises(ConfigError, match=r"^x.toml: turbo = \{'boost': 1\}: unknown table"):
        parse_config(text + "\n[turbo]\nboost = 1\n", source="x.toml")


def test_cross_field_check_supply_above_return():
    with pytest.raises(ConfigError, match="return_pressure_Pa = 4000000.0: must be below supply_pressure_Pa"):
        parse_config(
            _edit("hydraulics.supply_pressure_Pa", "3.0e6").replace(
                "return_pressure_Pa = 0.2e6", "return_pressure_Pa = 4.0e6"
            ),
            source="x.toml",
        )


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml: configuration file not found"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[rig\nname=1")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_config(bad)


def test_schema_lists_every_key_with_unit_and_meaning():
    rows = schema_rows()
    keys = {r[0] for r in rows}
    assert "actuator.area_m2" in keys and "speed_compensation.gain_s_m" in keys
    assert all(r[3] for r in rows)


@given(st.text(max_size=300))
def test_arbitrary_text_is_accepted_or_refused_cleanly(text):
    try:
        parse_config(text, source="fuzz.toml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.toml")


@given(
    st.sampled_from([r for r in schema_rows() if r[1] not in ("",)]),
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**12), 10**12),
        st.booleans(),
        st.text(max_size=5),
    ),
)
def test_any_value_for_any_key_is_accepted_or_refused_with_its_key(row, value):
    key = row[0]
    table, name = key.split(".", 1)
    if isinstance(value, str):
        literal = json.dumps(value)  # a JSON string is a valid TOML basic string
    elif isinstance(value, bool):
        literal = "true" if value else "false"
    elif isinstance(value, float):
        literal = (
            repr(value)
            if value == value and abs(value) != float("inf")
            else ("nan" if value != value else ("inf" if value > 0 else "-inf"))
        )
    else:
        literal = str(value)
    try:
        text = _edit(key, literal)
    except (AssertionError, ValueError):
        return  # key lives in a table of another module's default layout
    try:
        parse_config(text, source="f.toml")
    except ConfigError as exc:
        assert str(exc).startswith("f.toml: ")


def test_a_section_cross_check_names_the_file():
    text = default_config_text().replace(
        'name = "force_high"\nchannel = "force"', 'name = "force_high"\nchannel = "forse"', 1
    )
    with pytest.raises(ConfigError) as err:
        parse_config(text, source="lab.toml")
    assert str(err.value).startswith("lab.toml: ")
    assert "forse" in str(err.value)
