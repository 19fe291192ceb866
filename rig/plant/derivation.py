"""Parameters the paper over-determines, derived each way it allows, so they can be checked.

The combined actuator area A appears three times in the paper: in section 4's flow consumption
(6.7 l/min for +/-20 mm at 0.5 Hz) and in section 6's two force/pressure pairs (2,100 N for
+/-0.75 MPa at 0.5 Hz, 3,400 N for +/-1.2 MPa at 1 Hz). The supply pressure follows from the
maximum force over that area. docs/parameters.md quotes these numbers.
"""

from __future__ import annotations

LPM = 1.0 / 60000.0  # m^3/s per l/min


def area_from_flow(mean_flow_lpm: float, amplitude_m: float, frequency_Hz: float) -> float:
    """A from the mean flow a sine motion draws: mean |v| = 4 f X, so A = Q / (4 f X)."""
    return mean_flow_lpm * LPM / (4.0 * frequency_Hz * amplitude_m)


def area_from_force_pressure(force_N: float, pressure_Pa: float) -> float:
    """A = F / dp for a force oscillation read with its pressure-differential oscillation."""
    return force_N / pressure_Pa


PAPER_AREAS_M2 = {
    "flow, section 4 (6.7 l/min, +/-20 mm, 0.5 Hz)": area_from_flow(6.7, 0.020, 0.5),
    "Figure 13 (2,100 N at +/-0.75 MPa)": area_from_force_pressure(2100.0, 0.75e6),
    "Figure 14 (3,400 N at +/-1.2 MPa)": area_from_force_pressure(3400.0, 1.2e6),
}


def derived_area_m2() -> float:
    """The mean of the three derivations (they agree within 1.5 %)."""
    values = list(PAPER_AREAS_M2.values())
    return sum(values) / len(values)


def area_spread() -> float:
    """(max - min) / mean of the three derivations."""
    values = list(PAPER_AREAS_M2.values())
    return (max(values) - min(values)) / derived_area_m2()


def supply_pressure_for(max_force_N: float, area_m2: float, return_pressure_Pa: float) -> float:
    """p_s such that the pair reaches max_force at the full pressure differential p_s - p_r."""
    return max_force_N / area_m2 + return_pressure_Pa


def curve_acceleration(speed_km_h: float, radius_m: float) -> float:
    """Centripetal acceleration v^2 / R (m/s^2)."""
    v = speed_km_h / 3.6
    return v * v / radius_m


def curve_force_per_bogie(car_body_mass_kg: float, bogies: int, speed_km_h: float, radius_m: float) -> float:
    """Lateral force one bogie's actuators develop to balance the car body in a curve (no cant)."""
    return car_body_mass_kg / bogies * curve_acceleration(speed_km_h, radius_m)
