"""The channels every run records, in the order of a row of the sample stream.

One table so that the supervisor (which fills rows), the HDF5 writer (which stores them with
their units), the terminal UI and the reports agree on names, units and meaning.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Channel:
    name: str
    unit: str
    description: str


CONTROL_CHANNELS: tuple[Channel, ...] = (
    Channel("time", "s", "Time since the start of the run (monotonic)"),
    Channel("seq", "1", "Sequence number of the sample at its source"),
    Channel("force_command", "N", "Force command F_c after the procedure and arming ramps"),
    Channel("force", "N", "Force feedback F = A (p1 - p2)"),
    Channel("p1", "Pa", "Control line 1 pressure (measured)"),
    Channel("p2", "Pa", "Control line 2 pressure (measured)"),
    Channel("dp", "Pa", "Pressure differential p1 - p2 (measured)"),
    Channel("supply_pressure", "Pa", "Servovalve supply port pressure, downstream of the shutoff valve"),
    Channel("velocity", "m/s", "Relative velocity bogie - car body (measured)"),
    Channel("position_command", "m", "Driving-actuator position setpoint"),
    Channel("position", "m", "Driving-actuator position (measured)"),
    Channel("valve_command", "1", "Servovalve command V_A sent to the D/A (-1..1 of rated current)"),
    Channel("V_I", "1", "Integrator output (after saturation)"),
    Channel("V_P", "1", "Proportional feedback through the lag network H_p(s)"),
    Channel("V_D", "1", "Derivative feedback"),
    Channel("V_C", "1", "Control signal X (V_I - V_P - V_D)"),
    Channel("V_S", "1", "Speed compensation signal Y G_v(s) velocity"),
    Channel("X", "1", "Load-adaptive gain X, equation (2)"),
    Channel("Y", "1", "Speed-compensation gain Y, equation (6)"),
    Channel("speed_compensation", "1", "1 when speed compensation is on"),
    Channel("solenoid", "1", "1 when the shutoff valve solenoid is commanded energised"),
    Channel("bypass_open", "1", "1 when the bypass valves report open"),
    Channel("state", "1", "Supervisor state code (see rig.supervisor.lifecycle.State)"),
    Channel("period", "s", "Time between the starts of this cycle and the previous one"),
    Channel("lateness", "s", "Start of this cycle after its deadline"),
    Channel("compute", "s", "Time from sample read to command written"),
)

CONTROL_INDEX: dict[str, int] = {c.name: i for i, c in enumerate(CONTROL_CHANNELS)}

# The transducers the I/O node samples, by their names above. A Sample holds them as consecutive fields
# in this order (rig.backend.SAMPLE_FIELDS p1_Pa .. supply_pressure_Pa), the simulated node reads and
# quantises them in this order, and a sensor fault names one of them.
SENSOR_CHANNELS: tuple[str, ...] = ("p1", "p2", "velocity", "position", "supply_pressure")

# The simulator's true plant values, stored apart so they are never taken for measurements.
TRUTH_CHANNELS: tuple[Channel, ...] = (
    Channel("p1", "Pa", "True control line 1 pressure"),
    Channel("p2", "Pa", "True control line 2 pressure"),
    Channel("force", "N", "True hydraulic force A (p1 - p2)"),
    Channel("actuator_position", "m", "True force-actuator extension (bogie - car body)"),
    Channel("actuator_velocity", "m/s", "True relative velocity"),
    Channel("drive_position", "m", "True driving-actuator position"),
    Channel("car_body_position", "m", "True car body position (0 in rig mode)"),
    Channel("spool", "1", "True servovalve spool position (units of rated opening)"),
    Channel("supply_pressure", "Pa", "True servovalve supply port pressure"),
    Channel("bypass_opening", "1", "True bypass valve opening (0 closed, 1 open)"),
    Channel("actuator_flow", "m^3/s", "Servovalve load flow into line 1"),
)

TRUTH_INDEX: dict[str, int] = {c.name: i for i, c in enumerate(TRUTH_CHANNELS)}
