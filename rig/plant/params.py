"""Plant parameters: the rig configuration turned into the flat array the compiled model reads.

Named indices (P_*) keep the array readable; ``plant_params(config)`` is the one place where paper
figures become model coefficients (rated points -> orifice coefficients, bandwidths -> rad/s).
"""

from __future__ import annotations

import math

import numpy as np

from rig.config import RigConfig
from rig.plant.hydraulics import orifice_coefficient

# Indices into the parameter array.
P_A = 0
P_L_HALF = 1
P_V_DEAD = 2
P_BETA = 3
P_T = 4
P_P_MIN = 5
P_PS = 6
P_PR = 7
P_K_EDGE = 8
P_G_LEAK = 9
P_WV = 10
P_ZV = 11
P_SPOOL_STOP = 12
P_K_ORIFICE = 13
P_K_BYPASS = 14
P_P_T_BYPASS = 15
P_PILOT_CLOSE = 16
P_PILOT_OPEN = 17
P_TAU_BYPASS = 18
P_TAU_SHUTOFF = 19
P_M_MOVING = 20
P_FC = 21
P_B_VISC = 22
P_V_FRIC = 23
P_K_STOP = 24
P_C_STOP = 25
P_A_D = 26
P_V_D_TOTAL = 27
P_K_EDGE_D = 28
P_TAU_VD = 29
P_B_D = 30
P_XD_STOP = 31
P_VEHICLE = 32
P_M_BODY = 33
P_K_SUSP = 34
P_C_SUSP = 35
P_WR = 36
P_ZR = 37
P_WVEL = 38
P_WPOS = 39
P_TAU_HPU = 40
P_K_FIX = 41  # rig mode: fixture stiffness to ground, N/m (0: rigid)
P_M_FIX = 42  # rig mode: fixture moving mass, kg
P_C_FIX = 43  # rig mode: fixture damping, N s/m
N_PARAMS = 44

# Assumption (docs/parameters.md): the lab power unit's pressure decays with this time constant on a
# loss of supply. Not a rig parameter a test engineer sets, so it is not in the configuration.
HPU_TIME_CONSTANT_S = 0.2


def plant_params(cfg: RigConfig) -> np.ndarray:
    """The compiled model's parameter array for a configuration."""
    h, a, sv, bp, da = cfg.hydraulics, cfg.actuator, cfg.servovalve, cfg.bypass, cfg.driving_actuator
    s, v = cfg.sensors, cfg.vehicle
    p = np.zeros(N_PARAMS)
    p[P_A] = a.area_m2
    p[P_L_HALF] = 0.5 * a.stroke_total_m
    p[P_V_DEAD] = a.dead_volume_per_line_m3
    p[P_BETA] = h.bulk_modulus_Pa
    p[P_T] = h.orifice_transition_Pa
    p[P_P_MIN] = h.min_pressure_Pa
    p[P_PS] = h.supply_pressure_Pa
    p[P_PR] = h.return_pressure_Pa
    # Rated flow at the rated total valve drop: half the drop across each of the two metering edges.
    p[P_K_EDGE] = orifice_coefficient(sv.rated_flow_m3_s, 0.5 * sv.rated_pressure_drop_Pa, h.orifice_transition_Pa)
    # Null leakage: two paths supply -> line -> return, two edges in series each, each edge at (ps-pr)/2.
    p[P_G_LEAK] = sv.null_leakage_m3_s / (h.supply_pressure_Pa - h.return_pressure_Pa)
    p[P_WV] = 2.0 * math.pi * sv.natural_frequency_Hz
    p[P_ZV] = sv.damping_ratio
    p[P_SPOOL_STOP] = sv.spool_stop
    p[P_K_ORIFICE] = (
        orifice_coefficient(bp.orifice_rated_flow_m3_s, bp.orifice_rated_pressure_Pa, h.orifice_transition_Pa)
        if bp.orifice_rated_flow_m3_s > 0
        else 0.0
    )
    p[P_K_BYPASS] = orifice_coefficient(
        bp.valve_rated_flow_m3_s, bp.valve_rated_pressure_drop_Pa, bp.valve_transition_Pa
    )
    p[P_P_T_BYPASS] = bp.valve_transition_Pa
    p[P_PILOT_CLOSE] = bp.pilot_close_Pa
    p[P_PILOT_OPEN] = bp.pilot_open_Pa
    p[P_TAU_BYPASS] = bp.valve_time_constant_s
    p[P_TAU_SHUTOFF] = cfg.shutoff_valve.time_constant_s
    p[P_M_MOVING] = da.moving_mass_kg + a.piston_mass_kg
    p[P_FC] = a.coulomb_friction_N
    p[P_B_VISC] = a.viscous_friction_N_s_m
    p[P_V_FRIC] = a.friction_velocity_m_s
    p[P_K_STOP] = a.end_stop_stiffness_N_m
    p[P_C_STOP] = a.end_stop_damping_N_s_m
    p[P_A_D] = da.area_m2
    p[P_V_D_TOTAL] = 2.0 * da.volume_per_chamber_m3
    p[P_K_EDGE_D] = orifice_coefficient(
        da.valve_rated_flow_m3_s, 0.5 * da.valve_rated_pressure_drop_Pa, h.orifice_transition_Pa
    )
    p[P_TAU_VD] = da.valve_time_constant_s
    p[P_B_D] = da.viscous_friction_N_s_m
    p[P_XD_STOP] = da.stroke_half_m
    p[P_VEHICLE] = 1.0 if cfg.rig.mode == "vehicle" else 0.0
    p[P_M_BODY] = v.car_body_mass_kg
    p[P_K_SUSP] = v.lateral_stiffness_N_m
    p[P_C_SUSP] = v.lateral_damping_N_s_m
    p[P_WR] = 2.0 * math.pi * s.pressure_natural_frequency_Hz
    p[P_ZR] = s.pressure_damping_ratio
    p[P_WVEL] = 2.0 * math.pi * s.velocity_bandwidth_Hz
    p[P_WPOS] = 2.0 * math.pi * s.position_bandwidth_Hz
    p[P_TAU_HPU] = HPU_TIME_CONSTANT_S
    p[P_K_FIX] = cfg.rig.fixture_stiffness_N_m
    p[P_M_FIX] = cfg.rig.fixture_mass_kg
    p[P_C_FIX] = cfg.rig.fixture_damping_N_s_m
    return p


def no_load_flow_gain(cfg: RigConfig) -> float:
    """G_Q: load flow per unit valve command at zero load pressure (m^3/s), from the edge law."""
    from rig.plant.hydraulics import orifice_shape

    h = cfg.hydraulics
    k = orifice_coefficient(
        cfg.servovalve.rated_flow_m3_s, 0.5 * cfg.servovalve.rated_pressure_drop_Pa, h.orifice_transition_Pa
    )
    return k * float(orifice_shape(0.5 * (h.supply_pressure_Pa - h.return_pressure_Pa), h.orifice_transition_Pa))
