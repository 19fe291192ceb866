"""Display names of the report's figures: one human label, unit and scale per summary.json key.

summary.json and the CSV tables keep their stable snake_case keys (names carry SI units); a
report shows each figure under the label here, in the unit here, and docs/analysis.md defines
it once under the same label. A key not listed is shown as it is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

# key -> (label, display unit, scale from the key's SI unit to the display unit)
LABELS: dict[str, tuple[str, str, float]] = {
    # every segment
    "mean_force_command_N": ("mean force command F_c", "kN", 1e-3),
    "max_abs_force_command_N": ("peak |F_c|", "kN", 1e-3),
    "mean_force_N": ("mean force F", "kN", 1e-3),
    "max_abs_force_error_N": ("peak force error |F - F_c|", "N", 1.0),
    "rms_force_error_N": ("rms force error F - F_c", "N", 1.0),
    "max_abs_dp_Pa": ("peak |dp|", "MPa", 1e-6),
    "position_min_m": ("lowest position", "mm", 1e3),
    "position_max_m": ("highest position", "mm", 1e3),
    "max_abs_velocity_m_s": ("peak |velocity|", "mm/s", 1e3),
    "compensation_fraction": ("share of rows with speed compensation on", "%", 100.0),
    # sine segments
    "frequency_Hz": ("test frequency", "Hz", 1.0),
    "window_cycles": ("steady cycles analysed", "", 1.0),
    "force_command_amplitude_N": ("force command amplitude ±F_c", "kN", 1e-3),
    "force_amplitude_N": ("force amplitude ±F", "kN", 1e-3),
    "force_error_amplitude_N": ("residual force amplitude ±(F - F_c)", "N", 1.0),
    "dp_amplitude_Pa": ("pressure differential amplitude ±dp", "MPa", 1e-6),
    "position_amplitude_m": ("displacement amplitude ±x", "mm", 1e3),
    "residual_force_N": ("residual force amplitude ±(F - F_c)", "N", 1.0),
    "displacement_amplitude_m": ("displacement amplitude ±x", "mm", 1e3),
    "artificial_stiffness_N_m": ("artificial stiffness k_art", "kN/m", 1e-3),
    "passive_stiffness_N_m": ("passive lateral stiffness k", "kN/m", 1e-3),
    "stiffness_ratio": ("k_art / k", "", 1.0),
    "mean_abs_flow_l_min": ("mean |actuator flow|", "l/min", 1.0),
    "gain": ("gain |F / F_c| at the test frequency", "", 1.0),
    "phase_deg": ("phase of F about F_c", "deg", 1.0),
    "force_error_psd_peak_Hz": ("strongest line of the force error spectrum", "Hz", 1.0),
    # oscillation
    "raw_half_peak_to_peak_N": ("raw half peak-to-peak of F - F_c", "N", 1.0),
    "hf_rms_N": ("rms of F - F_c above the band floor", "N", 1.0),
    "hf_band_low_Hz": ("band floor", "Hz", 1.0),
    "oscillation_frequency_Hz": ("oscillation frequency", "Hz", 1.0),
    # ramp
    "ramp_max_error_N": ("ramp: peak tracking error", "N", 1.0),
    "ramp_rms_error_N": ("ramp: rms tracking error", "N", 1.0),
    "ramp_overshoot_pct": ("ramp: overshoot", "%", 1.0),
    "ramp_lag_s": ("ramp: lag", "ms", 1e3),
    "ramp_settling_time_s": ("ramp: 2 % settling time", "s", 1.0),
    "ramp_step_height_N": ("ramp: step height", "kN", 1e-3),
    # sweep
    "bandwidth_3dB_Hz": ("-3 dB bandwidth", "Hz", 1.0),
    "phase_10Hz_deg": ("phase at 10 Hz", "deg", 1.0),
    "steps": ("frequency response points", "", 1.0),
    "min_frequency_Hz": ("lowest frequency", "Hz", 1.0),
    "max_frequency_Hz": ("highest frequency", "Hz", 1.0),
    "min_coherence": ("lowest coherence", "", 1.0),
}

# the figures a test's summary table shows for each kind of segment, in order
SUMMARY_KEYS: dict[str, tuple[str, ...]] = {
    "sine_disturbance": (
        "frequency_Hz",
        "displacement_amplitude_m",
        "dp_amplitude_Pa",
        "residual_force_N",
        "artificial_stiffness_N_m",
        "stiffness_ratio",
        "mean_abs_flow_l_min",
        "hf_rms_N",
    ),
    "sine_force": (
        "frequency_Hz",
        "force_command_amplitude_N",
        "gain",
        "phase_deg",
        "residual_force_N",
        "force_error_amplitude_N",
        "hf_rms_N",
    ),
    "ramp": ("ramp_step_height_N", "ramp_max_error_N", "ramp_overshoot_pct", "ramp_lag_s", "ramp_settling_time_s"),
    "sweep": ("min_frequency_Hz", "max_frequency_Hz", "bandwidth_3dB_Hz", "phase_10Hz_deg", "min_coherence"),
}
COMMON_KEYS = ("mean_force_command_N", "rms_force_error_N", "max_abs_force_error_N")


def label(key: str) -> str:
    """``label (unit)`` of a figure key, or the key itself when it has no display name."""
    entry = LABELS.get(key)
    if entry is None:
        return key
    name, unit, _ = entry
    return f"{name} ({unit})" if unit else name


def shown(key: str, value: Any) -> Any:
    """A figure's value in its display unit (None stays None)."""
    entry = LABELS.get(key)
    if entry is None or not isinstance(value, (int, float)) or isinstance(value, bool):
        return value
    return value * entry[2]


def summary_rows(segment: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """(label with unit, value in that unit) of the figures a segment's summary shows."""
    fig = segment["figures"]
    keys = SUMMARY_KEYS.get(segment["kind"], ()) + COMMON_KEYS
    return [(label(k), shown(k, fig.get(k))) for k in dict.fromkeys(keys) if k in fig]
