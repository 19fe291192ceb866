"""Every bad input to a procedure file is refused with file, key path, value and allowed range."""

from __future__ import annotations

import pytest

from rig.config import load_config
from rig.errors import ProcedureError
from rig.procedure import Hold, Ramp, SineDisturbance, Sweep, check, loads

CFG = load_config()


def refusal(text: str) -> str:
    """The message a procedure text is refused with (schema or envelope)."""
    with pytest.raises(ProcedureError) as info:
        check(loads(text, "t.toml", CFG), CFG)
    return str(info.value)


def sine(**over: object) -> str:
    values = {"amplitude_m": "0.0125", "frequency_Hz": "0.5", "cycles": "4"}
    values.update({k: str(v) for k, v in over.items()})
    body = "\n".join(f"{k} = {v}" for k, v in values.items())
    return f'[[segment]]\nkind = "sine_disturbance"\n{body}\n'


KNOWN_SINE = "acquisition_rate_Hz, amplitude_m, cycles, frequency_Hz, name, speed_compensation, taper_cycles"

CASES = [
    # unknown keys
    (
        "unknown key",
        sine(amplitdue_m=0.0125),
        f"t.toml: segment[0].amplitdue_m = 0.0125: unknown key for kind = 'sine_disturbance' (known: {KNOWN_SINE})",
    ),
    (
        "unknown top-level key",
        '[[segmnet]]\nkind = "hold"\nduration_s = 1\n',
        "t.toml: segmnet = [{'kind': 'hold', 'duration_s': 1}]: unknown key for a procedure file "
        "(known: acceptance, procedure, segment)",
    ),
    (
        "unknown [procedure] key",
        '[procedure]\nnmae = "x"\n[[segment]]\nkind = "hold"\nduration_s = 1\n',
        "t.toml: procedure.nmae = 'x': unknown key for [procedure] (known: acquisition_rate_Hz, description, "
        "name, parameters, speed_compensation)",
    ),
    (
        "derived key",
        sine(duration_s=8),
        "t.toml: segment[0].duration_s = 8: not settable for kind = 'sine_disturbance': set by cycles / frequency_Hz",
    ),
    (
        "unknown kind",
        '[[segment]]\nkind = "jump"\n',
        "t.toml: segment[0].kind = 'jump': expected one of ramp, hold, sine_disturbance, sine_force, sweep, curve",
    ),
    # wrong types
    (
        "string for a number",
        sine(frequency_Hz='"fast"'),
        "t.toml: segment[0].frequency_Hz = 'fast': expected a number (Hz)",
    ),
    ("bool for a number", sine(cycles="true"), "t.toml: segment[0].cycles = True: expected a number (no unit)"),
    (
        "string for a bool",
        sine(speed_compensation='"yes"'),
        "t.toml: segment[0].speed_compensation = 'yes': expected true or false",
    ),
    (
        "float for an integer",
        '[[segment]]\nkind = "sweep"\nstart_frequency_Hz = 1\nstop_frequency_Hz = 10\namplitude_N = 100\nsteps = 2.5\n',
        "t.toml: segment[0].steps = 2.5: expected an integer (>= 2 and <= 10000)",
    ),
    (
        "table for a number",
        sine(amplitude_m="{ value = 1 }"),
        "t.toml: segment[0].amplitude_m = {'value': 1}: expected a number (m)",
    ),
    (
        "bad choice",
        '[[segment]]\nkind = "ramp"\nforce_N = 1\nduration_s = 1\nshape = "s-curve"\n',
        "t.toml: segment[0].shape = 's-curve': expected one of linear, cosine",
    ),
    (
        "segment not an array",
        '[segment]\nkind = "hold"\nduration_s = 1\n',
        "t.toml: segment = {'kind': 'hold', 'duration_s': 1}: expected an array of tables: write [[segment]] for each",
    ),
    # zero / negative frequencies and durations
    ("zero frequency", sine(frequency_Hz=0), "t.toml: segment[0].frequency_Hz = 0: allowed > 0 Hz"),
    ("negative frequency", sine(frequency_Hz=-2.0), "t.toml: segment[0].frequency_Hz = -2.0: allowed > 0 Hz"),
    (
        "zero duration",
        '[[segment]]\nkind = "hold"\nduration_s = 0\n',
        "t.toml: segment[0].duration_s = 0: allowed > 0 s",
    ),
    (
        "negative ramp time",
        '[[segment]]\nkind = "ramp"\nforce_N = 1000\nduration_s = -1.63\n',
        "t.toml: segment[0].duration_s = -1.63: allowed > 0 s",
    ),
    ("zero cycles", sine(cycles=0), "t.toml: segment[0].cycles = 0: allowed > 0"),
    (
        "negative start frequency",
        '[[segment]]\nkind = "sweep"\nstart_frequency_Hz = -1\nstop_frequency_Hz = 10\namplitude_N = 100\n',
        "t.toml: segment[0].start_frequency_Hz = -1: allowed > 0 Hz",
    ),
    (
        "shorter than a control period",
        '[[segment]]\nkind = "hold"\nduration_s = 0.0001\n',
        "t.toml: segment[0].duration_s = 0.0001: allowed >= 0.001 s (one control period at control.rate_Hz = 1000)",
    ),
    # not a number
    ("nan", sine(frequency_Hz="nan"), "t.toml: segment[0].frequency_Hz = nan: expected a finite number (> 0 Hz)"),
    ("inf", sine(amplitude_m="inf"), "t.toml: segment[0].amplitude_m = inf: expected a finite number (> 0 m)"),
    (
        "-inf force",
        '[[segment]]\nkind = "ramp"\nforce_N = -inf\nduration_s = 1\n',
        "t.toml: segment[0].force_N = -inf: expected a finite number (any finite number N)",
    ),
    (
        "integer too large for a float",
        '[[segment]]\nkind = "ramp"\nforce_N = 9223372036854775807\nduration_s = 1\n',
        "t.toml: segment[0].force_N = 9223372036854775807: force command reaches 9223372036854775808 N: "
        "allowed |force| <= 78000 N (actuator.max_force_N)",
    ),
    # amplitudes beyond the stroke
    (
        "amplitude beyond the end stops",
        sine(amplitude_m=0.2, frequency_Hz=0.1, cycles=4),
        "t.toml: segment[0].amplitude_m = 0.2: position setpoint reaches 200.0 mm: allowed |position| < 130 mm "
        "(force-actuator end stops, actuator.stroke_total_m / 2)",
    ),
    (
        "amplitude at the end stops",
        sine(amplitude_m=0.13, frequency_Hz=0.1, cycles=4),
        "t.toml: segment[0].amplitude_m = 0.13: position setpoint reaches 130.0 mm: allowed |position| < 130 mm "
        "(force-actuator end stops, actuator.stroke_total_m / 2)",
    ),
    (
        "offset plus amplitude beyond the stops",
        '[[segment]]\nkind = "ramp"\nforce_N = 0\nposition_m = 0.1\nduration_s = 5\nshape = "cosine"\n'
        + sine(amplitude_m=0.04, frequency_Hz=0.1, cycles=4),
        "t.toml: segment[1].amplitude_m = 0.04: position setpoint reaches 140.0 mm: allowed |position| < 130 mm "
        "(force-actuator end stops, actuator.stroke_total_m / 2)",
    ),
    # forces beyond 78 kN
    (
        "ramp beyond 78 kN",
        '[[segment]]\nkind = "ramp"\nforce_N = 78001\nduration_s = 2\n',
        "t.toml: segment[0].force_N = 78001: force command reaches 78001 N: allowed |force| <= 78000 N "
        "(actuator.max_force_N)",
    ),
    (
        "negative ramp beyond 78 kN",
        '[[segment]]\nkind = "ramp"\nforce_N = -80000.0\nduration_s = 2\n',
        "t.toml: segment[0].force_N = -80000.0: force command reaches -80000 N: allowed |force| <= 78000 N "
        "(actuator.max_force_N)",
    ),
    (
        "sine force beyond 78 kN",
        '[[segment]]\nkind = "sine_force"\nmean_N = 40000\namplitude_N = 40000\nfrequency_Hz = 1\ncycles = 4\n',
        "t.toml: segment[0].mean_N = 40000: force command reaches 80000 N: allowed |force| <= 78000 N "
        "(actuator.max_force_N)",
    ),
    (
        "sweep amplitude beyond 78 kN",
        '[[segment]]\nkind = "sweep"\nstart_frequency_Hz = 1\nstop_frequency_Hz = 10\namplitude_N = 79000\n',
        "t.toml: segment[0].amplitude_N = 79000: force command reaches 79000 N: allowed |force| <= 78000 N "
        "(actuator.max_force_N)",
    ),
    (
        "curve too fast for 78 kN",
        '[[segment]]\nkind = "curve"\nspeed_km_h = 300\nradius_m = 1000\ntransition_m = 100\ncurve_length_m = 100\n',
        "t.toml: segment[0].speed_km_h = 300: force command reaches 152778 N: allowed |force| <= 78000 N "
        "(actuator.max_force_N)",
    ),
    # other envelope limits
    (
        "velocity beyond the transducer",
        sine(amplitude_m=0.0125, frequency_Hz=8, cycles=8),
        "t.toml: segment[0].frequency_Hz = 8: setpoint velocity reaches 0.628 m/s: allowed <= 0.5 m/s "
        "(sensors.velocity_max_m_s, the velocity transducer's range)",
    ),
    (
        "frequency beyond a tenth of the control rate",
        '[[segment]]\nkind = "sweep"\nstart_frequency_Hz = 1\nstop_frequency_Hz = 200\namplitude_N = 100\n',
        "t.toml: segment[0].stop_frequency_Hz = 200: allowed <= 100 Hz (control.rate_Hz / 10: at least 10 control "
        "periods per cycle)",
    ),
    (
        "acquisition rate that does not divide the control rate",
        sine(acquisition_rate_Hz=300),
        "t.toml: segment[0].acquisition_rate_Hz = 300: must divide the control rate 1000 Hz (control.rate_Hz) into "
        "a whole number of periods",
    ),
    (
        "acquisition rate above the control rate",
        "[procedure]\nacquisition_rate_Hz = 2000\n" + sine(),
        "t.toml: procedure.acquisition_rate_Hz = 2000: must divide the control rate 1000 Hz (control.rate_Hz) into "
        "a whole number of periods",
    ),
    (
        "test longer than a day",
        '[[segment]]\nkind = "hold"\nduration_s = 90000\n',
        "t.toml: segment[0].duration_s = 90000: the test would last 90000 s: allowed <= 86400 s per test",
    ),
    # cross-field
    (
        "taper longer than the cycles allow",
        sine(cycles=5, taper_cycles=3),
        "t.toml: segment[0].taper_cycles = 3: allowed <= cycles / 2 = 2.5 (the taper in and the taper out are part "
        "of the cycles)",
    ),
    (
        "sweep of one frequency",
        '[[segment]]\nkind = "sweep"\nstart_frequency_Hz = 5\nstop_frequency_Hz = 5\namplitude_N = 100\n',
        "t.toml: segment[0].stop_frequency_Hz = 5: must differ from start_frequency_Hz (use sine_force for one "
        "frequency)",
    ),
    (
        "stepped option on a swept sweep",
        '[[segment]]\nkind = "sweep"\nmode = "swept"\nstart_frequency_Hz = 1\nstop_frequency_Hz = 5\n'
        "amplitude_N = 100\nduration_s = 10\nsteps = 4\n",
        "t.toml: segment[0].steps = 4: only for mode = 'stepped'",
    ),
    (
        "swept sweep without its duration",
        '[[segment]]\nkind = "sweep"\nmode = "swept"\nstart_frequency_Hz = 1\nstop_frequency_Hz = 5\n'
        "amplitude_N = 100\n",
        "t.toml: segment[0].duration_s = (missing): required for mode = 'swept' (s, > 0)",
    ),
    (
        "cant beyond its range",
        '[[segment]]\nkind = "curve"\nspeed_km_h = 100\nradius_m = 1000\ntransition_m = 100\ncurve_length_m = 100\n'
        "cant_m = 0.3\n",
        "t.toml: segment[0].cant_m = 0.3: allowed >= 0 m and <= 0.25 m",
    ),
    # missing things
    (
        "missing required key",
        '[[segment]]\nkind = "sine_disturbance"\namplitude_m = 0.01\ncycles = 3\n',
        "t.toml: segment[0].frequency_Hz = (missing): required: Frequency of the sine (> 0 Hz)",
    ),
    (
        "missing kind",
        "[[segment]]\nduration_s = 1\n",
        "t.toml: segment[0].kind = (missing): required: one of ramp, hold, sine_disturbance, sine_force, sweep, curve",
    ),
    (
        "no segments",
        '[procedure]\nname = "empty"\n',
        "t.toml: segment = (missing): a procedure needs at least one [[segment]]",
    ),
    # acceptance
    (
        "acceptance of an unknown segment",
        sine(name='"a"') + '[[acceptance]]\nsegment = "b"\nmax_residual_force_N = 1\n',
        "t.toml: acceptance[0].segment = 'b': no segment of that name (segments: 'a')",
    ),
    (
        "acceptance without a limit",
        sine() + "[[acceptance]]\nsettle_s = 1\n",
        "t.toml: acceptance[0] = {}: needs a limit: max_residual_force_N, max_rms_force_error_N, "
        "max_raw_half_peak_to_peak_N, max_hf_rms_N or no_oscillation = true",
    ),
    (
        "negative acceptance limit",
        sine() + "[[acceptance]]\nmax_residual_force_N = -5\n",
        "t.toml: acceptance[0].max_residual_force_N = -5: allowed > 0 N",
    ),
    # parameters
    (
        "unknown parameter",
        '[[segment]]\nkind = "hold"\nduration_s = "$time"\n',
        "t.toml: segment[0].duration_s = '$time': unknown parameter (parameters: none declared)",
    ),
    (
        "parameter of the wrong type",
        '[procedure.parameters]\ntime = "long"\n[[segment]]\nkind = "hold"\nduration_s = "$time"\n',
        "t.toml: segment[0].duration_s = 'long': expected a number (s)",
    ),
]


@pytest.mark.parametrize("text,message", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_with_exact_message(text: str, message: str) -> None:
    assert refusal(text) == message


def test_not_toml_names_the_line() -> None:
    msg = refusal('[[segment]]\nkind = "hold"\nduration_s = = 1\n')
    assert msg.startswith("t.toml: line 3 = 'duration_s = = 1': not valid TOML: Invalid value (at line 3")


def test_refused_not_clipped_at_the_limit() -> None:
    """78,000 N exactly is allowed and planned as 78,000 N; one newton more is refused."""
    plan = check(loads('[[segment]]\nkind = "ramp"\nforce_N = 78000\nduration_s = 2\n', "t.toml", CFG), CFG)
    assert plan.segments[0].peak_force_N == 78000.0
    assert "78001" in refusal('[[segment]]\nkind = "ramp"\nforce_N = 78001\nduration_s = 2\n')


def test_python_built_segments_validate_themselves() -> None:
    with pytest.raises(ProcedureError) as info:
        SineDisturbance(amplitude_m=0.01, frequency_Hz=float("nan"), cycles=3)
    assert str(info.value) == "<python>: sine_disturbance.frequency_Hz = nan: expected a finite number (> 0 Hz)"
    with pytest.raises(ProcedureError) as info:
        Hold(duration_s=-1.0)
    assert str(info.value) == "<python>: hold.duration_s = -1.0: allowed > 0 s"
    with pytest.raises(ProcedureError, match=r"ramp.force_N = '1 kN': expected a number \(N\)"):
        Ramp(force_N="1 kN", duration_s=1.0)  # type: ignore[arg-type]
    with pytest.raises(ProcedureError, match="only for mode = 'stepped'"):
        Sweep(start_frequency_Hz=1, stop_frequency_Hz=2, amplitude_N=1, mode="swept", duration_s=1, steps=3)


def test_procedure_error_is_a_value_error() -> None:
    with pytest.raises(ValueError):
        loads('[[segment]]\nkind = "hold"\nduration_s = 0\n', "t.toml", CFG)


def test_defaults_fill_segments_and_names_are_made() -> None:
    proc = loads(
        "[procedure]\nspeed_compensation = true\nacquisition_rate_Hz = 500\n"
        + sine()
        + '[[segment]]\nkind = "hold"\nduration_s = 1\nspeed_compensation = false\n',
        "t.toml",
        CFG,
    )
    a, b = proc.segments
    assert (a.speed_compensation, a.acquisition_rate_Hz) == (True, 500)
    assert (b.speed_compensation, b.acquisition_rate_Hz) == (False, 500)
    assert a.name == "disturbance ±12.5 mm 0.5 Hz" and b.name == "hold 1 s"
    assert proc.name == "t"
    assert len(proc.sha256) == 64


def test_every_key_is_documented() -> None:
    from pathlib import Path

    from rig.procedure.acceptance import Criterion
    from rig.procedure.schema import input_fields
    from rig.procedure.segments import KINDS

    doc = Path("docs/procedures.md").read_text(encoding="utf-8")
    for kind, cls in KINDS.items():
        assert f"`{kind}`" in doc
        for f in input_fields(cls):
            assert f"`{f.name}`" in doc, f"{kind}.{f.name} is not in docs/procedures.md"
    for f in input_fields(Criterion):
        assert f"`{f.name}`" in doc
