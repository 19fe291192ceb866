"""The tables that describe the rig itself: [rig], [hydraulics], [actuator], [servovalve], [bypass],
[shutoff_valve], [driving_actuator], [vehicle], [sensors].

Values and their sources: rig/data/demonstrator.toml and docs/parameters.md. Upper bounds are
far beyond any rig of this kind (a 100 MPa supply, a 1 m^2 piston, a 10 kHz transducer): they
only refuse a figure that makes no physical sense or would make the simulator's integration
step absurdly small.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.config.schema import POS, q


@dataclass(frozen=True)
class RigSection:
    name: str = q("", "Name of this rig configuration")
    mode: str = q(
        "",
        "rig: car-body side fixed (Figure 10); vehicle: car body on the passive suspension",
        choices=("rig", "vehicle"),
    )
    fixture_stiffness_N_m: float = q(
        "N/m",
        "rig mode: stiffness of the car-body-side fixture to ground (0: rigid, Figure 10 as drawn)",
        0.0,
        1e12,
        default=0.0,
    )
    fixture_mass_kg: float = q("kg", "rig mode: moving mass of a compliant fixture", **POS, hi=1e6, default=500.0)
    fixture_damping_N_s_m: float = q(
        "N s/m", "rig mode: damping of a compliant fixture to ground", 0.0, 1e9, default=0.0
    )


@dataclass(frozen=True)
class Hydraulics:
    supply_pressure_Pa: float = q("Pa", "Supply pressure p_s (gauge)", **POS, hi=1e8)
    return_pressure_Pa: float = q("Pa", "Return line pressure (gauge)", 0.0, 5e6)
    bulk_modulus_Pa: float = q("Pa", "Effective fluid bulk modulus, hoses included", **POS, hi=1e10)
    orifice_transition_Pa: float = q("Pa", "Pressure below which orifice flow turns laminar", **POS, hi=1e7)
    min_pressure_Pa: float = q("Pa", "Lowest line pressure (cavitation floor, gauge)", -1e5, 1e6)


@dataclass(frozen=True)
class Actuator:
    area_m2: float = q("m^2", "Combined balanced area A of the opposed pair", **POS, hi=1.0)
    stroke_total_m: float = q("m", "Total available stroke (end stop to end stop)", **POS, hi=10.0)
    stroke_nominal_m: float = q("m", "Nominal travel (peak to peak)", **POS, hi=10.0)
    dead_volume_per_line_m3: float = q("m^3", "Oil volume per control line outside the chambers", **POS, hi=1.0)
    piston_mass_kg: float = q("kg", "Mass m of the actuator pistons and rods", **POS, hi=1e4)
    coulomb_friction_N: float = q("N", "Seal Coulomb friction of the pair", 0.0, 1e6)
    viscous_friction_N_s_m: float = q("N s/m", "Seal viscous friction of the pair", 0.0, 1e9)
    friction_velocity_m_s: float = q("m/s", "Velocity over which Coulomb friction builds up", **POS, hi=1.0)
    end_stop_stiffness_N_m: float = q("N/m", "Stiffness of the mechanical end stops", **POS, hi=1e12)
    end_stop_damping_N_s_m: float = q("N s/m", "Damping of the mechanical end stops", 0.0, 1e10)
    max_force_N: float = q("N", "Maximum force of the pair (paper section 4)", **POS, hi=1e8)


@dataclass(frozen=True)
class Servovalve:
    rated_flow_m3_s: float = q("m^3/s", "Rated flow at the rated valve pressure drop", **POS, hi=0.1)
    rated_pressure_drop_Pa: float = q("Pa", "Rated total valve drop (both metering edges)", **POS, hi=1e8)
    natural_frequency_Hz: float = q("Hz", "Spool natural frequency", **POS, hi=1e4)
    damping_ratio: float = q("", "Spool damping ratio", **POS, hi=10.0)
    spool_stop: float = q("", "Spool end stop, in units of rated opening", 1.0, 2.0)
    null_leakage_m3_s: float = q("m^3/s", "Internal leakage at null with supply pressure on", 0.0, 0.01)


@dataclass(frozen=True)
class Bypass:
    orifice_rated_flow_m3_s: float = q("m^3/s", "Fixed bypass orifice flow at its rated drop", 0.0, 0.1)
    orifice_rated_pressure_Pa: float = q("Pa", "Fixed bypass orifice rated pressure drop", **POS, hi=1e8)
    valve_rated_flow_m3_s: float = q("m^3/s", "Bypass valves (pair) flow when open", **POS, hi=0.1)
    valve_rated_pressure_drop_Pa: float = q("Pa", "Bypass valves (pair) drop at rated flow", **POS, hi=1e8)
    valve_transition_Pa: float = q("Pa", "Laminar transition pressure of the bypass valves", **POS, hi=1e7)
    pilot_close_Pa: float = q("Pa", "Pilot pressure at which the bypass valves are fully closed", **POS, hi=1e8)
    pilot_open_Pa: float = q("Pa", "Pilot pressure below which the bypass valves are fully open", 0.0, 1e8)
    valve_time_constant_s: float = q("s", "Bypass valve poppet time constant", **POS, hi=10.0)


@dataclass(frozen=True)
class ShutoffValve:
    time_constant_s: float = q("s", "Solenoid shutoff valve response (supply port and pilots)", **POS, hi=10.0)


@dataclass(frozen=True)
class DrivingActuator:
    area_m2: float = q("m^2", "Driving actuator piston area (symmetric)", **POS, hi=1.0)
    moving_mass_kg: float = q("kg", "Moving mass: driving piston, rod and fixture", **POS, hi=1e5)
    volume_per_chamber_m3: float = q("m^3", "Oil volume per chamber at mid stroke", **POS, hi=1.0)
    valve_rated_flow_m3_s: float = q("m^3/s", "Driving servovalve rated flow", **POS, hi=0.1)
    valve_rated_pressure_drop_Pa: float = q("Pa", "Driving servovalve rated total drop", **POS, hi=1e8)
    valve_time_constant_s: float = q("s", "Driving servovalve first-order time constant", **POS, hi=10.0)
    viscous_friction_N_s_m: float = q("N s/m", "Driving actuator viscous friction", 0.0, 1e9)
    stroke_half_m: float = q("m", "Driving actuator hard stops at +/- this position", **POS, hi=10.0)
    position_gain_1_m: float = q("1/m", "Position controller proportional gain (valve per metre)", **POS, hi=1e5)
    velocity_feedforward_s_m: float = q("s/m", "Position controller velocity feedforward", 0.0, 1e3)
    max_acceleration_m_s2: float = q(
        "m/s^2",
        "Commanded acceleration a hold's or a resume's taper of the disturbance stays within",
        **POS,
        hi=1e3,
        default=10.0,
    )


@dataclass(frozen=True)
class Vehicle:
    car_body_mass_kg: float = q("kg", "Car body mass on the fixture (section 4)", **POS, hi=1e6)
    lateral_stiffness_N_m: float = q("N/m", "Passive lateral suspension stiffness k", 0.0, 1e10)
    lateral_damping_N_s_m: float = q("N s/m", "Passive lateral suspension damping c", 0.0, 1e9)
    bogies_per_car: int = q("", "Bogies sharing the car body's lateral force", 1, 4)


@dataclass(frozen=True)
class Sensors:
    pressure_min_Pa: float = q("Pa", "Pressure transducer range, low end", -1e6, 1e6)
    pressure_max_Pa: float = q("Pa", "Pressure transducer range, high end", **POS, hi=1e9)
    pressure_natural_frequency_Hz: float = q("Hz", "Pressure transducer and filter resonance", **POS, hi=1e5)
    pressure_damping_ratio: float = q("", "Pressure transducer filter damping", **POS, hi=10.0)
    pressure_noise_Pa: float = q("Pa", "Pressure noise, one standard deviation", 0.0, 1e7)
    velocity_max_m_s: float = q("m/s", "Velocity transducer range (+/-)", **POS, hi=100.0)
    velocity_bandwidth_Hz: float = q("Hz", "Velocity transducer first-order bandwidth", **POS, hi=1e5)
    velocity_noise_m_s: float = q("m/s", "Velocity noise, one standard deviation", 0.0, 10.0)
    position_max_m: float = q("m", "Driving actuator position transducer range (+/-)", **POS, hi=10.0)
    position_bandwidth_Hz: float = q("Hz", "Position transducer first-order bandwidth", **POS, hi=1e5)
    position_noise_m: float = q("m", "Position noise, one standard deviation", 0.0, 1.0)
    adc_bits: int = q("bit", "A/D converter resolution", 8, 24)
    dac_bits: int = q("bit", "D/A converter resolution on the valve command", 8, 24)
