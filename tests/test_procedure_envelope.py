"""The envelope check: valve flow, stroke, the paper's figures, and the plan it returns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.config import load_config
from rig.errors import ProcedureError
from rig.procedure import (
    Curve,
    Envelope,
    Hold,
    Ramp,
    SineDisturbance,
    SineForce,
    Sweep,
    check,
    check_segment,
    loads,
)
from rig.procedure.protocol import Setpoint

CFG = load_config()
ENV = Envelope.from_config(CFG)
L_MIN = 60_000.0

FLOW_HUNGRY = """
[[segment]]
kind = "ramp"
force_N = 70000
duration_s = 3

[[segment]]
kind = "sine_disturbance"
amplitude_m = 0.0125
frequency_Hz = 5
cycles = 10
"""


def test_more_flow_than_the_servovalve_has_is_refused() -> None:
    """+/-12.5 mm at 5 Hz needs A 2 pi f X = 66 l/min; at 70 kN only 28.06 - 0.2 - 25.0 = 2.86 MPa is
    left across the valve, which then passes 58 l/min * sqrt(2.86 / 3) = 56.6 l/min."""
    with pytest.raises(ProcedureError) as info:
        check(loads(FLOW_HUNGRY, "flow.toml", CFG), CFG)
    assert str(info.value) == (
        "flow.toml: segment[1].frequency_Hz = 5: needs 66.0 l/min (A |v|) while the force is 70000 N, but the "
        "servovalve passes 56.6 l/min at that load pressure (servovalve.rated_flow_m3_s 58 l/min at 3 MPa drop; "
        "2.86 MPa left)"
    )


def test_same_disturbance_at_zero_force_fits() -> None:
    """The refusal above is the load pressure's doing: at 0 N the valve has 177 l/min."""
    plan = check(loads(FLOW_HUNGRY.replace("70000", "0"), "flow.toml", CFG), CFG)
    row = plan.segments[1]
    assert row.flow_needed_m3_s * L_MIN == pytest.approx(
        CFG.actuator.area_m2 * 2 * math.pi * 5 * 0.0125 * L_MIN, rel=1e-3
    )
    expected_avail = CFG.servovalve.rated_flow_m3_s * math.sqrt(
        (CFG.hydraulics.supply_pressure_Pa - CFG.hydraulics.return_pressure_Pa) / CFG.servovalve.rated_pressure_drop_Pa
    )
    assert row.flow_available_m3_s == pytest.approx(expected_avail)


def test_driving_actuator_valve_is_checked_too() -> None:
    small = CFG.replace(driving_actuator={"valve_rated_flow_m3_s": 2e-4})
    text = '[[segment]]\nkind = "sine_disturbance"\namplitude_m = 0.0125\nfrequency_Hz = 2\ncycles = 10\n'
    with pytest.raises(ProcedureError) as info:
        check(loads(text, "d.toml", small), small)
    assert str(info.value).startswith("d.toml: segment[0].frequency_Hz = 2: the driving actuator needs 47.")
    check(loads(text, "d.toml", CFG), CFG)  # the demonstrator's valve has the flow


def test_paper_flow_case_needs_6_7_l_min_on_average() -> None:
    """Section 4: +/-20 mm at 0.5 Hz draws an average 6.7 l/min (A * 4 X f)."""
    row, _ = check_segment(
        SineDisturbance(amplitude_m=0.020, frequency_Hz=0.5, cycles=4, taper_cycles=0),
        Setpoint(),
        ENV,
        "<test>",
        "segment[0]",
        0,
    )
    assert row.mean_flow_m3_s * L_MIN == pytest.approx(6.72, abs=0.01)
    assert row.flow_needed_m3_s * L_MIN == pytest.approx(10.56, abs=0.01)  # A 2 pi f X
    assert row.peak_position_m == pytest.approx(0.020)


def test_paper_files_plan_as_the_paper_says() -> None:
    from rig.procedure import load

    camp = load("procedures/paper/campaign.toml", CFG)
    plan = check(camp, CFG)
    by_name = {t.name: p for t, p in plan.tests}
    ramp = by_name["fig08-ramp-55kN"].segments[1]
    assert (ramp.kind, ramp.duration_s, ramp.peak_force_N) == ("ramp", 1.63, 55000.0)
    fig13 = by_name["fig13-33kN-0.5Hz"]
    sines = [s for s in fig13.segments if s.kind == "sine_disturbance"]
    assert [s.speed_compensation for s in sines] == [True, False]  # (a) with, (b) without
    assert all(s.peak_force_N == 33000.0 and s.peak_position_m == pytest.approx(0.0125) for s in sines)
    fig09 = by_name["fig09-frequency-response"].segments[1]
    assert fig09.peak_force_N == pytest.approx(5000.0, rel=1e-3)
    flow = by_name["flow-20mm-0.5Hz"].segments[1]
    assert flow.flow_needed_m3_s * L_MIN == pytest.approx(10.56, abs=0.02)
    assert len(plan.tests) == 11
    assert not plan.warnings


def test_curve_gives_the_papers_forces() -> None:
    """Section 6: 55,000 N at 220 km/h on 1,500 m; 33,000 N for 1.5 m/s^2 (44 t on two bogies)."""
    c = Curve.on(CFG, speed_km_h=220, radius_m=1500, transition_m=100, curve_length_m=200)
    assert c.curve_force_N == pytest.approx(55000, rel=0.005)
    assert 100 / c.speed_m_s == pytest.approx(1.63, abs=0.01)  # Figure 8's ramp time over a 100 m transition
    v = math.sqrt(1.5 * 1500) * 3.6  # 170 km/h on 1,500 m
    c15 = Curve.on(CFG, speed_km_h=v, radius_m=1500, transition_m=50, curve_length_m=0)
    assert c15.curve_force_N == pytest.approx(33000)
    assert v == pytest.approx(170, abs=1)
    cant = Curve.on(CFG, speed_km_h=220, radius_m=1500, transition_m=100, curve_length_m=200, cant_m=0.15)
    assert cant.lateral_acceleration_m_s2 == pytest.approx(c.speed_m_s**2 / 1500 - 9.80665 * 0.1)
    neg = Curve.on(CFG, speed_km_h=220, radius_m=1500, transition_m=100, curve_length_m=200, direction="negative")
    assert neg.curve_force_N == -c.curve_force_N


def test_curve_profile_ramps_along_the_transitions() -> None:
    c = Curve.on(
        CFG,
        speed_km_h=180,
        radius_m=1500,
        straight_before_m=50,
        transition_m=100,
        curve_length_m=100,
        exit_transition_m=50,
        straight_after_m=50,
    )
    v = c.speed_m_s
    t = np.array([0, 49, 100, 150, 250, 275, 300, 350]) / v
    f, x = c.setpoints(t, Setpoint(0.0, 0.003))
    F = c.curve_force_N
    np.testing.assert_allclose(f, [0, 0, F / 2, F, F, F / 2, 0, 0], atol=1e-6)
    np.testing.assert_array_equal(x, 0.003)
    assert c.duration_s == pytest.approx(350 / v)


def test_sine_disturbance_tapers_and_is_about_the_present_position() -> None:
    s = SineDisturbance(amplitude_m=0.01, frequency_Hz=1.0, cycles=5, taper_cycles=1)
    t = np.linspace(0, s.duration_s, 5001)
    f, x = s.setpoints(t, Setpoint(1234.0, 0.02))
    np.testing.assert_array_equal(f, 1234.0)
    assert x[0] == pytest.approx(0.02) and x[-1] == pytest.approx(0.02)
    v = np.gradient(x, t)
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3  # no velocity step at either end
    assert np.max(x) == pytest.approx(0.03, abs=1e-6)  # full amplitude in the middle cycles
    assert np.max(np.abs(x[t < 1.0] - 0.02)) < 0.01  # tapered during the first cycle


def test_position_offset_then_sine_warns_beyond_nominal_travel() -> None:
    text = (
        '[[segment]]\nkind = "ramp"\nforce_N = 0\nposition_m = 0.03\nduration_s = 4\nshape = "cosine"\n'
        '[[segment]]\nkind = "sine_disturbance"\namplitude_m = 0.01\nfrequency_Hz = 0.5\ncycles = 4\n'
    )
    plan = check(loads(text, "w.toml", CFG), CFG)
    assert plan.segments[1].peak_position_m == pytest.approx(0.04)
    assert any("beyond the nominal travel ±20 mm" in w for w in plan.warnings)
    assert any("ends at 0 N, 30 mm" in w for w in plan.warnings)


def test_stepped_sweep_dwells_whole_cycles_and_returns_to_the_mean() -> None:
    s = Sweep(
        start_frequency_Hz=1,
        stop_frequency_Hz=100,
        amplitude_N=5000,
        mean_N=1000,
        steps=5,
        dwell_cycles=4,
        min_dwell_s=0.5,
    )
    np.testing.assert_allclose(s.frequencies_Hz(), [1, 10**0.5, 10, 10**1.5, 100])
    np.testing.assert_array_equal(s.step_cycles(), [4, 4, 5, 16, 50])
    bounds = s.step_bounds_s()
    assert s.duration_s == pytest.approx(bounds[-1])
    f, _ = s.setpoints(bounds, Setpoint(0.0, 0.0))
    np.testing.assert_allclose(f, 1000.0, atol=1e-6)  # every step starts and ends at the mean
    swept = Sweep(
        start_frequency_Hz=1, stop_frequency_Hz=10, amplitude_N=100, mode="swept", duration_s=10, spacing="linear"
    )
    ph = swept.phase_rad(np.array([0.0, 10.0]))
    assert ph[1] == pytest.approx(2 * math.pi * (1 * 10 + 9 * 10 / 2))


def test_ramp_and_sine_force_setpoints() -> None:
    r = Ramp(force_N=55000, duration_s=1.63)
    f, x = r.setpoints(np.array([0, 0.815, 1.63, 2.0]), Setpoint(0.0, 0.001))
    np.testing.assert_allclose(f, [0, 27500, 55000, 55000])
    np.testing.assert_array_equal(x, 0.001)
    sf = SineForce(amplitude_N=5000, frequency_Hz=2, cycles=6, taper_cycles=0)
    f, _ = sf.setpoints(np.array([0.125]), Setpoint(33000.0, 0.0))
    assert f[0] == pytest.approx(38000)  # about the present force


def test_python_procedure_gets_results_and_bad_segments_are_located(tmp_path) -> None:
    from rig.procedure import load

    good = tmp_path / "ok.py"
    good.write_text(
        "from rig.procedure import Hold, Ramp\n"
        "SEEN = []\n"
        "def procedure(config, level=1000.0):\n"
        "    r = yield Ramp(force_N=level, duration_s=1)\n"
        "    SEEN.append(r)\n"
        "    yield Hold(duration_s=r.end_setpoint.force_N / 1000)\n"
    )
    plan = check(load(good, CFG), CFG)
    assert [s.kind for s in plan.segments] == ["ramp", "hold"]
    assert plan.segments[1].duration_s == 1.0 and plan.dry_run
    bad = tmp_path / "bad.py"
    bad.write_text(
        "from rig.procedure import Hold\n"
        "def procedure(config):\n"
        "    yield Hold(duration_s=1)\n"
        "    yield Hold(duration_s=-2)\n"
    )
    with pytest.raises(ProcedureError) as info:
        check(load(bad, CFG), CFG)
    assert str(info.value) == f"{bad}: segment[1].duration_s = -2: allowed > 0 s"


def test_custom_segment_that_jumps_is_refused(tmp_path) -> None:
    jump = tmp_path / "jump.py"
    jump.write_text(
        "import numpy as np\n"
        "class Jump:\n"
        "    name = 'jump'; kind = 'custom'; duration_s = 1.0; speed_compensation = None\n"
        "    def setpoints(self, t, start):\n"
        "        return np.zeros_like(t), np.full_like(t, 0.01)\n"
        "def procedure(config):\n"
        "    return [Jump()]\n"
    )
    from rig.procedure import load

    with pytest.raises(ProcedureError) as info:
        check(load(jump, CFG), CFG)
    assert str(info.value) == (
        f"{jump}: segment[0] = 'jump': position setpoint steps from 0 mm to 10 mm at the "
        "start: the driving actuator cannot jump"
    )


def test_python_procedure_that_raises_names_the_line(tmp_path) -> None:
    from rig.procedure import load

    p = tmp_path / "boom.py"
    p.write_text(
        "from rig.procedure import Hold\n"
        "def procedure(config):\n"
        "    yield Hold(duration_s=1)\n"
        "    raise RuntimeError('sensor table missing')\n"
    )
    with pytest.raises(ProcedureError) as info:
        check(load(p, CFG), CFG)
    assert str(info.value) == (
        f"{p}: line 4 = \"raise RuntimeError('sensor table missing')\": the procedure "
        "raised: RuntimeError: sensor table missing"
    )
    p2 = tmp_path / "nofn.py"
    p2.write_text("x = 1\n")
    with pytest.raises(ProcedureError) as info:
        load(p2, CFG)
    assert str(info.value) == (
        f"{p2}: procedure = (missing): define procedure(config) returning or yielding segments (docs/procedures.md)"
    )
    p3 = tmp_path / "syntax.py"
    p3.write_text("def procedure(config)\n    pass\n")
    with pytest.raises(
        ProcedureError,
        match=r"syntax.py: line 1 = 'def procedure\(config\)': cannot load the "
        r"procedure: SyntaxError",
    ):
        load(p3, CFG)


def test_plan_table_shows_each_segment_and_the_duration() -> None:
    from rig.procedure import load

    plan = check(load("procedures/paper/fig13_33kN_0p5Hz.toml", CFG), CFG)
    text = plan.table()
    lines = text.splitlines()
    assert lines[0].startswith("procedures/paper/fig13_33kN_0p5Hz.toml: fig13-33kN-0.5Hz")
    assert "flow l/min" in lines[1] and "comp" in lines[1]
    assert any("(a) compensation on" in ln and " on " in ln and "6.6 / 134" in ln for ln in lines)
    assert plan.duration_s == pytest.approx(2 + 1 + 8 + 1 + 8 + 1 + 2)
    assert lines[-1].startswith("estimated duration: 23.0 s in 7 segment(s)")


def test_segment_to_table_round_trips() -> None:
    from rig.procedure.segments import KINDS

    for seg in (
        Ramp(force_N=1.0, duration_s=2.0, position_m=0.01),
        Hold(duration_s=3.0, speed_compensation=True),
        SineDisturbance(amplitude_m=0.01, frequency_Hz=2.0, cycles=3, acquisition_rate_Hz=500),
        Sweep(start_frequency_Hz=1, stop_frequency_Hz=5, amplitude_N=10, steps=3),
    ):
        table = seg.to_table()
        rebuilt = KINDS[table.pop("kind")](**table)
        assert rebuilt == seg
