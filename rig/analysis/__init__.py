"""Signal analysis for rig logs: pure functions of numpy arrays in SI units, no I/O.

Reused by the paper-table benchmark and the offline reports; see docs/analysis.md.
"""

from rig.analysis.flow import flow_from_velocity, mean_abs_flow, mean_flow
from rig.analysis.frequency_response import (
    FrequencyResponse,
    StepWindow,
    bandwidth_3dB,
    chirp_points,
    chirp_response,
    frequency_response,
    phase_at,
    stepped_sine_response,
    swept_sine_response,
)
from rig.analysis.oscillation import HighFrequency, Oscillation, band_floor_Hz, high_frequency, oscillation
from rig.analysis.oscillation_stream import OscillationStream, oscillation_chunks
from rig.analysis.ramp import RampMetrics, ramp_metrics
from rig.analysis.sine import (
    SineFit,
    TrackingError,
    half_peak_to_peak,
    peak_to_peak,
    sine_fit,
    sine_fit_chunks,
    tracking_error,
)
from rig.analysis.window import AnalysisError, window_slice

__all__ = [
    "AnalysisError",
    "FrequencyResponse",
    "HighFrequency",
    "Oscillation",
    "OscillationStream",
    "RampMetrics",
    "SineFit",
    "StepWindow",
    "TrackingError",
    "band_floor_Hz",
    "bandwidth_3dB",
    "chirp_points",
    "chirp_response",
    "flow_from_velocity",
    "frequency_response",
    "half_peak_to_peak",
    "high_frequency",
    "mean_abs_flow",
    "mean_flow",
    "oscillation",
    "oscillation_chunks",
    "peak_to_peak",
    "phase_at",
    "ramp_metrics",
    "sine_fit",
    "sine_fit_chunks",
    "stepped_sine_response",
    "swept_sine_response",
    "tracking_error",
    "window_slice",
]
