"""Amplitude search: how large a disturbance keeps the residual force under a limit?

A Python procedure, for what a file cannot express: a loop over measured results. At a
steady 33,000 N with speed compensation on, it applies +/-2.5 mm, +/-5 mm ... up to
+/-12.5 mm at 1 Hz and stops raising the amplitude once the largest force error of a
disturbance exceeds LIMIT_N. The supervisor sends each segment's result back into the
generator (``result = yield segment``); ``rig check`` dry-runs it with empty metrics, so the
check covers the full sequence.
"""

from rig.procedure import Hold, Ramp, SineDisturbance

NAME = "amplitude-search-33kN-1Hz"
LIMIT_N = 4000.0
ACCEPTANCE = [{"segment": "ramp back to 0", "max_residual_force_N": 5000.0}]


def procedure(config, force_N=33000.0, frequency_Hz=1.0):
    yield Ramp(name="ramp to the force", force_N=force_N, duration_s=2.0)
    yield Hold(name="settle", duration_s=1.0)
    for amplitude_mm in (2.5, 5.0, 7.5, 10.0, 12.5):
        result = yield SineDisturbance(
            name=f"±{amplitude_mm:g} mm",
            amplitude_m=amplitude_mm / 1000.0,
            frequency_Hz=frequency_Hz,
            cycles=5,
            taper_cycles=1.0,
            speed_compensation=True,
        )
        worst = result.metrics.get("force_error_max_N", 0.0) if result is not None else 0.0
        if worst > LIMIT_N:
            break
        yield Hold(name=f"after ±{amplitude_mm:g} mm", duration_s=0.5)
    yield Ramp(name="ramp back to 0", force_N=0.0, duration_s=2.0)
