"""The interlocks of the arming and stopping sequences, as the limit firings their events record.

The compiled sequences (rig.supervisor.kernel) detect them and fire the trip themselves, in the very
cycle; these functions only word what happened, from the figures the cycle recorded.
"""

from __future__ import annotations

from rig.supervisor.limits import Firing
from rig.supervisor.settings import SupervisorSettings


def arm_timeout(s: SupervisorSettings, supply_Pa: float, p1_Pa: float, p2_Pa: float, bypass_open: bool) -> Firing:
    """Not armed within arm_timeout_s: which of the three conditions were unmet."""
    ok_p = p1_Pa >= s.arm_min_line_pressure_Pa and p2_Pa >= s.arm_min_line_pressure_Pa
    ok_s = supply_Pa >= s.arm_min_supply_pressure_Pa
    causes = []
    if not ok_s:
        causes.append(f"supply pressure {supply_Pa:.4g} Pa below {s.arm_min_supply_pressure_Pa:g} Pa")
    if not ok_p:
        causes.append(
            f"line pressures p1 {p1_Pa:.4g} Pa, p2 {p2_Pa:.4g} Pa (need {s.arm_min_line_pressure_Pa:g} Pa each)"
        )
    if bypass_open:
        causes.append("bypass valves still open")
    if not ok_s:
        value, thr, channel = supply_Pa, s.arm_min_supply_pressure_Pa, "supply_pressure"
    elif not ok_p:
        value, thr, channel = min(p1_Pa, p2_Pa), s.arm_min_line_pressure_Pa, "p1"
    else:
        value, thr, channel = 1.0, 0.0, "bypass_open"
    msg = f"arm_timeout: not armed after {s.arm_timeout_s:g} s: {'; '.join(causes)} -> trip"
    return Firing("arm_timeout", "interlock", channel, "trip", float(value), float(thr), msg)


def shutoff_response(s: SupervisorSettings, supply_Pa: float) -> Firing:
    """De-energised, but the supply port is still pressurised after disarm_timeout_s."""
    return Firing(
        "shutoff_response",
        "interlock",
        "supply_pressure",
        "trip",
        float(supply_Pa),
        s.safe_supply_pressure_Pa,
        f"shutoff_response: supply pressure {supply_Pa:.4g} Pa still above {s.safe_supply_pressure_Pa:g} Pa "
        f"{s.disarm_timeout_s:g} s after de-energising the shutoff valve -> trip",
    )


def bypass_response(s: SupervisorSettings) -> Firing:
    """De-energised, but the bypass valves do not report open after disarm_timeout_s."""
    return Firing(
        "bypass_response",
        "interlock",
        "bypass_open",
        "trip",
        0.0,
        1.0,
        f"bypass_response: bypass valves not open {s.disarm_timeout_s:g} s after de-energising the shutoff "
        "valve -> trip",
    )
