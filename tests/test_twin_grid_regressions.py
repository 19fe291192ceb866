"""The force loop on the nonlinear twin, through the real procedure path (bench/twin_grid.py's
run_test_rows: procedure text -> check -> supervisor on the simulated rig -> stream rows).

The regressions of issue 11: the 78 Hz bursts under load without compensation, the dead band's
steady error, the metering-direction gain near null, and a reduction factor that must not depend
on the disturbance's amplitude.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.analysis.oscillation import high_frequency
from rig.channels import CONTROL_INDEX
from rig.control.blocks import load_adaptive_gain

REPO = Path(__file__).resolve().parents[1]


def _twin_grid():
    spec = importlib.util.spec_from_file_location("twin_grid", REPO / "bench" / "twin_grid.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("twin_grid", mod)
    spec.loader.exec_module(mod)
    return mod


grid = _twin_grid()


def _disturbance(force_N: float, amplitude_m: float, frequency_Hz: float, comp: bool, cycles: float) -> str:
    return (
        f'[[segment]]\nkind = "ramp"\nforce_N = {force_N!r}\nduration_s = 1.5\n'
        f'[[segment]]\nkind = "hold"\nduration_s = 0.5\n'
        f'[[segment]]\nkind = "sine_disturbance"\nname = "d"\namplitude_m = {amplitude_m!r}\n'
        f"frequency_Hz = {frequency_Hz!r}\ncycles = {cycles!r}\ntaper_cycles = 1.0\n"
        f"speed_compensation = {'true' if comp else 'false'}\n"
    )


def _hold(force_N: float, hold_s: float = 3.0) -> str:
    return (
        f'[[segment]]\nkind = "ramp"\nforce_N = {force_N!r}\nduration_s = 1.0\n'
        f'[[segment]]\nkind = "hold"\nname = "h"\nduration_s = {hold_s!r}\n'
    )


def _segment(rows, name: str, settle_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows of segment ``name`` after ``settle_s``, to its planned end."""
    names = [s[0] for s in rows.segments]
    i = names.index(name)
    t0 = rows.segments[i][1]
    t1 = t0 + float(rows.segments[i][2]["duration_s"])
    t = rows.rows[:, CONTROL_INDEX["time"]]
    sel = (t >= t0 + settle_s) & (t < t1)
    return t[sel], rows.rows[sel]


def _error(r: np.ndarray) -> np.ndarray:
    return r[:, CONTROL_INDEX["force"]] - r[:, CONTROL_INDEX["force_command"]]


@pytest.mark.parametrize("comp", [False, True])
def test_50kN_disturbance_is_quiet_where_the_loop_burst_at_78_Hz(cfg, comp):
    """Issue 11: 50 kN, +/-12.5 mm at 1 Hz, compensation off oscillated at 78 Hz with 2.4 kN rms above
    30 Hz (peak |F - F_c| 8.5 kN): the loop's gain on the relieving half-cycle. Now noise only."""
    rows = grid.run_test_rows(cfg, _disturbance(50000.0, 0.0125, 1.0, comp, 4.0))
    assert rows.status == "completed"
    t, r = _segment(rows, "d", 1.0)  # after the taper in
    e = _error(r)
    hf = high_frequency(t, e, 30.0, 1.0)
    assert hf.rms < 100.0, (hf.rms, hf.dominant_Hz)
    assert np.abs(e).max() < (2000.0 if not comp else 700.0)  # the bursts peaked at 8.5 kN


@pytest.mark.parametrize("force", [0.0, 33000.0, -55000.0])
def test_holding_without_the_dead_band_is_noise_only(cfg, force):
    """With no dead band the integrator works to zero error: no friction limit cycle (the loop
    measures the hydraulic force, which the valve sets through the oil whether the piston sticks
    or not), the error is the transducers' noise (2 x 5 kPa on 2.8e-3 m^2, about 20 N rms)."""
    assert cfg.control.dead_band_N == 0.0
    rows = grid.run_test_rows(cfg, _hold(force))
    t, r = _segment(rows, "h", 1.0)
    e = _error(r)
    assert abs(e.mean()) < 3.0
    assert e.std() < 35.0
    # nothing slow either: 0.1 s means of the error stay at the noise's level
    means = e[: e.size // 100 * 100].reshape(-1, 100).mean(axis=1)
    assert np.abs(means).max() < 12.0


def test_the_dead_band_leaves_a_steady_error_the_integrator_cannot_remove(cfg):
    """The 150 N dead band the paper's block diagram has: at 33 kN the integrator freezes inside
    it and the error stands near the band's edge (issue 11 measured 97 N)."""
    banded = cfg.replace(control={"dead_band_N": 150.0})
    rows = grid.run_test_rows(banded, _hold(33000.0))
    _, r = _segment(rows, "h", 1.0)
    assert -150.0 < _error(r).mean() < -60.0


def test_metering_direction_gain_does_not_chatter_where_the_valve_sits_near_null(cfg):
    """Holding a load the valve sits a few thousandths open (the leakage it makes up), inside the
    command noise at low loads. The blended X moves with the demand instead of jumping between its
    two sides' values, and from 20 kN it stays on the metering side; a bare sign switch (blend
    1e-9) jumps the whole way from one cycle to the next at 5 kN."""
    a, ps, d, k = cfg.actuator.area_m2, cfg.hydraulics.supply_pressure_Pa, cfg.control.x_delta_Pa, 1.0
    crisp = cfg.replace(control={"metering_blend": 1e-9})
    for force in (5000.0, 20000.0, 55000.0):
        x_meter = load_adaptive_gain(force, a, ps, d, k, 1.0)
        x_relieve = load_adaptive_gain(force, a, ps, d, k, -1.0)
        span = x_meter - x_relieve
        _, r = _segment(grid.run_test_rows(cfg, _hold(force, 2.0)), "h", 0.5)
        x = r[:, CONTROL_INDEX["X"]]
        assert np.abs(np.diff(x)).max() < 0.5 * span
        if force >= 20000.0:
            assert x.min() > 0.5 * (x_meter + x_relieve)
        if force == 5000.0:
            _, rc = _segment(grid.run_test_rows(crisp, _hold(force, 2.0)), "h", 0.5)
            assert np.abs(np.diff(rc[:, CONTROL_INDEX["X"]])).max() > 0.9 * span


def test_the_reduction_factor_does_not_depend_on_the_amplitude(cfg):
    """Issue 11: at 0 N, 1.5 Hz the dead band made the factor 4.9 / 4.7 / 7.3 at 2 / 5 / 12.5 mm.
    Without it the compensation removes the same fraction at every amplitude."""
    factors = []
    for amplitude in (0.002, 0.0125):
        p = grid.grid_point(None, 0.0, amplitude, 1.5)
        assert max(p["hf_rms_off_N"], p["hf_rms_on_N"]) < 100.0
        factors.append(p["reduction_factor"])
    assert factors[0] == pytest.approx(factors[1], rel=0.15)
    assert min(factors) > 8.0


def test_direction_aware_compensation_at_20kN(cfg):
    """Issue 11's case for equation (6): 20 kN, +/-10 mm, 1 Hz. Y read with |F| alone measured
    726 / 242 N (factor 3.0), a direction-aware reading 726 / 146 N (5.0). Here Y takes the metering
    direction X does: the loaded residual is within 1.3 times the unloaded one."""
    loaded = grid.grid_point(None, 20000.0, 0.010, 1.0)
    unloaded = grid.grid_point(None, 0.0, 0.010, 1.0)
    assert loaded["reduction_factor"] > 5.0
    assert loaded["residual_on_N"] < 1.3 * unloaded["residual_on_N"]
