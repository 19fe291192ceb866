"""Configuration files as overlays on the packaged default: merging, provenance, refusals."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.config import (
    DEFAULT_SOURCE,
    LimitsConfig,
    RigConfig,
    SupervisorSettings,
    load_config,
    merged_text,
    parse_config,
)
from rig.config.limits import STATE_LABELS
from rig.config.links import SLCAN_BITRATES
from rig.errors import ConfigError

DEFAULT = load_config()


def _file(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _detectors(cfg: RigConfig) -> dict[str, object]:
    return {d.name: d for d in cfg.limits.detector}


def test_a_file_that_sets_only_can_is_a_whole_configuration(tmp_path: Path) -> None:
    lab = _file(tmp_path, "lab.toml", '[can]\ninterface = "pcan"\nchannel = "PCAN_USBBUS1"\nbitrate_bit_s = 500000\n')
    cfg = load_config(lab)
    assert (cfg.can.interface, cfg.can.channel, cfg.can.bitrate_bit_s) == ("pcan", "PCAN_USBBUS1", 500_000)
    assert cfg.can.io_node_id == DEFAULT.can.io_node_id  # untouched keys keep the default's values
    assert cfg.actuator == DEFAULT.actuator and cfg.limits == DEFAULT.limits
    assert cfg.origin("can.channel") == str(lab)
    assert cfg.origin("can.io_node_id") == DEFAULT_SOURCE
    assert cfg.origin("actuator.area_m2") == DEFAULT_SOURCE
    assert cfg.source == f"{DEFAULT_SOURCE} + {lab}"


def test_later_files_win_key_by_key(tmp_path: Path) -> None:
    a = _file(tmp_path, "a.toml", '[can]\nchannel = "can1"\nbitrate_bit_s = 500000\n[control]\ndead_band_N = 10.0\n')
    b = _file(tmp_path, "b.toml", '[can]\nchannel = "can2"\n')
    cfg = load_config([a, b])
    assert cfg.can.channel == "can2" and cfg.origin("can.channel") == str(b)
    assert cfg.can.bitrate_bit_s == 500_000 and cfg.origin("can.bitrate_bit_s") == str(a)
    assert cfg.control.dead_band_N == 10.0 and cfg.origin("control.dead_band_N") == str(a)
    assert [layer.source for layer in cfg.layers] == [DEFAULT_SOURCE, str(a), str(b)]


def test_the_merged_text_is_complete_and_says_where_each_value_came_from(tmp_path: Path) -> None:
    lab_text = '[can]\nchannel = "can7"\n\n[[limits.detector]]\nname = "force_high"\nhigh = 60000.0\n'
    lab = _file(tmp_path, "lab.toml", lab_text)
    cfg = load_config(lab)
    again = parse_config(cfg.text, source="log")  # on its own, nothing filled in from the default
    assert again == cfg
    lines = cfg.text.splitlines()
    assert any(line.startswith('channel = "can7"') and line.endswith(f"# {lab}") for line in lines)
    assert any(line.startswith("supply_pressure_Pa = ") and line.endswith(f"# {DEFAULT_SOURCE}") for line in lines)
    # the layers with their sha256 in the header, the overlay's own text at the end
    assert f"layer 2: {lab}  sha256 {cfg.layers[1].sha256}" in cfg.text
    assert "\n".join("# " + line if line else "#" for line in lab_text.splitlines()) in cfg.text


def test_the_default_alone_keeps_its_own_text() -> None:
    assert DEFAULT.text.startswith("# The paper's technological demonstrator")
    assert parse_config(DEFAULT.text) == DEFAULT
    assert parse_config(merged_text(DEFAULT)) == DEFAULT


def test_detectors_are_amended_appended_replaced_and_removed_by_name(tmp_path: Path) -> None:
    before = _detectors(DEFAULT)
    assert "force_high" in before and "supply_low" in before and "force_trip" in before
    lab = _file(
        tmp_path,
        "lab.toml",
        """
[[limits.detector]]
name = "force_high"
high = 60000.0

[[limits.detector]]
name = "supply_low"
remove = true

[[limits.detector]]
name = "force_trip"
replace = true
channel = "force"
abs_max = 70000.0
action = "trip"

[[limits.detector]]
name = "line_p1_lab"
channel = "p1"
high = 2.9e7
action = "stop"
""",
    )
    cfg = load_config(lab)
    after = _detectors(cfg)
    assert "supply_low" not in after
    names = [d.name for d in cfg.limits.detector]
    assert names[-1] == "line_p1_lab"  # a new name is appended
    old_order = [n for n in (d.name for d in DEFAULT.limits.detector) if n != "supply_low"]
    assert names[:-1] == old_order  # amended and replaced ones keep their place
    amended, old = after["force_high"], before["force_high"]
    assert amended.high == 60000.0 and amended.action == old.action and amended.channel == old.channel
    assert cfg.origin("limits.detector[force_high].high") == str(lab)
    assert cfg.origin("limits.detector[force_high].action") == DEFAULT_SOURCE
    replaced = after["force_trip"]
    assert replaced.abs_max == 70000.0 and replaced.persistence_cycles == 1  # nothing kept from the old one
    assert cfg.origin("limits.detector[force_trip].persistence_cycles") == "default"
    assert parse_config(cfg.text) == cfg


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[can]\nchanel = "can1"\n', "lab.toml: can.chanel = 'can1': unknown key (known: "),
        ("[turbo]\nboost = 1\n", "lab.toml: turbo = {'boost': 1}: unknown table (known: "),
        ("[can]\nchannel = 5\n", "lab.toml: can.channel = 5: expected a string"),
        ("[control]\nrate_Hz = 0.0\n", "lab.toml: control.rate_Hz = 0.0: allowed > 0 Hz and <= 5000 Hz"),
        ('[[limits.detector]]\nname = "nope"\nremove = true\n', "lab.toml: limits.detector[0].name = 'nope': no entry"),
        (
            '[[limits.detector]]\nname = "nope"\nreplace = true\nchannel = "p1"\nhigh = 1.0\naction = "trip"\n',
            "lab.toml: limits.detector[0].name = 'nope': no entry of that name to replace",
        ),
        (
            '[[limits.detector]]\nname = "force_high"\nremove = true\nhigh = 1.0\n',
            "lab.toml: limits.detector[0].high: remove = true takes only name",
        ),
        (
            '[[limits.detector]]\nname = "force_high"\nhigh = 1.0\n'
            '[[limits.detector]]\nname = "force_high"\nhigh = 2.0\n',
            "lab.toml: limits.detector[1].name = 'force_high': name used twice in this file",
        ),
        ("[[limits.detector]]\nhigh = 1.0\n", "lab.toml: limits.detector[0].name: missing"),
        (
            '[[limits.detector]]\nname = "force_high"\nhihg = 1.0\n',
            "lab.toml: limits.detector[0].hihg = 1.0: unknown key",
        ),
        ('[[limits.detector]]\nname = "force_high"\nremove = "yes"\n', "lab.toml: limits.detector[0].remove = 'yes'"),
        ("[limits]\ndetector = 3\n", "lab.toml: limits.detector = 3: expected an array of tables"),
        (  # an amendment that makes the detector inconsistent: the overlay is named
            '[[limits.detector]]\nname = "force_high"\nkind = "tracking"\n',
            "lab.toml: limits.detector 'force_high': channel = 'force': a tracking detector watches force_error",
        ),
    ],
)
def test_an_overlay_is_refused_naming_its_file_key_and_value(tmp_path: Path, text: str, message: str) -> None:
    lab = _file(tmp_path, "lab.toml", text)
    with pytest.raises(ConfigError) as err:
        load_config(lab)
    assert str(err.value).startswith(str(tmp_path / message.split(": ", 1)[0]) + ": " + message.split(": ", 1)[1])


def test_a_value_is_refused_naming_the_file_that_set_it(tmp_path: Path) -> None:
    good = _file(tmp_path, "good.toml", "[supervisor]\nblock_rows = 10000\n")
    big = _file(tmp_path, "big.toml", "[logging]\nqueue_blocks = 1000000\n")
    with pytest.raises(ConfigError, match=rf"^{big}: logging.queue_blocks = 1000000: with supervisor.block_rows"):
        load_config([good, big])
    slcan = _file(tmp_path, "slcan.toml", '[can]\ninterface = "slcan"\nbitrate_bit_s = 123456\n')
    with pytest.raises(ConfigError, match=rf"^{slcan}: can.bitrate_bit_s = 123456: an slcan adapter takes only"):
        load_config(slcan)


def test_replace_in_code_is_checked_and_recorded() -> None:
    quiet = DEFAULT.replace(sensors={"pressure_noise_Pa": 0.0})
    assert quiet.sensors.pressure_noise_Pa == 0.0
    assert quiet.origin("sensors.pressure_noise_Pa") == "code (RigConfig.replace)"
    assert quiet.origin("sensors.position_noise_m") == DEFAULT_SOURCE
    assert parse_config(quiet.text) == quiet
    assert quiet.layers[-1].text == "[sensors]\npressure_noise_Pa = 0.0\n"
    fewer = DEFAULT.replace(limits=LimitsConfig(DEFAULT.limits.detector[1:]))
    gone = DEFAULT.limits.detector[0].name
    assert f'name = "{gone}"\nremove = true' in fewer.layers[-1].text
    assert parse_config(fewer.text) == fewer
    with pytest.raises(ConfigError, match=r"supervisor.block_rows = 0: allowed >= 1"):
        DEFAULT.replace(supervisor={"block_rows": 0})
    with pytest.raises(ConfigError, match="unknown table"):
        DEFAULT.replace(turbo={"boost": 1})


def test_sections_built_in_code_default_when_left_out() -> None:
    kwargs = {name: getattr(DEFAULT, name) for name in ("rig", "hydraulics", "actuator", "servovalve", "bypass")}
    kwargs |= {n: getattr(DEFAULT, n) for n in ("shutoff_valve", "driving_actuator", "vehicle", "sensors", "control")}
    cfg = RigConfig(**kwargs, speed_compensation=DEFAULT.speed_compensation, simulation=DEFAULT.simulation)
    assert cfg.supervisor == SupervisorSettings() and cfg.limits.detector == ()


_SCALARS = st.fixed_dictionaries(
    {},
    optional={
        "channel": st.text(st.characters(codec="utf-8", categories=["L", "N", "P", "S", "Zs"]), max_size=20),
        "bitrate_bit_s": st.integers(10_000, 1_000_000),
        "read_timeout_s": st.floats(0.0, 1.0),
        "lockstep": st.booleans(),
        "io_node_id": st.integers(1, 126),
    },
)


@given(_SCALARS, st.floats(0.0, 1e6), st.sampled_from(STATE_LABELS))
def test_any_valid_overlay_survives_the_round_trip_through_its_merged_text(can, dead_band, state) -> None:
    from rig.config.model import ConfigLayer
    from rig.config.toml_text import render_data

    data = {"control": {"dead_band_N": dead_band}}
    if can:
        data["can"] = can
    overlay = ConfigLayer("fuzz.toml", render_data(data))
    detector = ConfigLayer(
        "det.toml",
        f'[[limits.detector]]\nname = "force_high"\nstates = ["{state}"]\n',
    )
    cfg = load_config(overlays=[overlay, detector])
    assert parse_config(cfg.text, "again") == cfg
    assert cfg.control.dead_band_N == dead_band
    for key, value in can.items():
        assert getattr(cfg.can, key) == value and cfg.origin(f"can.{key}") == "fuzz.toml"


def test_state_labels_are_the_supervisor_states() -> None:
    from rig.supervisor.lifecycle import State

    assert tuple(s.label for s in State) == STATE_LABELS


def test_slcan_rates_are_python_cans() -> None:
    from can.interfaces.slcan import slcanBus

    assert tuple(sorted(slcanBus._BITRATES)) == SLCAN_BITRATES


def test_the_configuration_imports_neither_drivers_nor_the_simulator_nor_the_supervisor() -> None:
    code = (
        "import sys, rig.config; rig.config.load_config(); "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('drivers', 'sim_backend') "
        "or m.startswith('rig.supervisor')); print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"
