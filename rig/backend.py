"""The one interface every backend implements: simulator, CAN driver, serial driver.

A fixed-rate controller's cycle (as ros2_control's read / update / write): ``read()`` returns
the next :class:`Sample`, the supervisor computes, ``write()`` sends a :class:`Command`. The same
cycle over flat float arrays (``read_into`` / ``write_array`` / ``truth_row_into``, fields in
:data:`SAMPLE_FIELDS` / :data:`COMMAND_FIELDS` / rig.channels.TRUTH_CHANNELS order) lets a backend
that can (the simulator) run a cycle without creating a Python object; by default they convert
to and from the objects, so a backend need only implement ``read()`` and ``write()``.
Backends are looked up by name in :data:`BACKENDS` and imported lazily, so the supervisor and
the procedures never know which one they talk to.
"""

from __future__ import annotations

import importlib
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from rig.errors import BackendError

if TYPE_CHECKING:
    import numpy as np

    from rig.config import RigConfig


@dataclass(frozen=True, slots=True)
class Sample:
    """One set of measurements, as the I/O node sampled it (SI units).

    ``seq`` increases by one per control period at the source; a repeated ``seq`` means no
    fresh data arrived. ``t_s`` is the source's own monotonic time stamp.
    """

    seq: int
    t_s: float
    p1_Pa: float
    p2_Pa: float
    velocity_m_s: float  # relative velocity bogie - car body (velocity transducer)
    position_m: float  # driving-actuator position (bogie displacement)
    supply_pressure_Pa: float  # supply pressure downstream of the shutoff valve
    valve_command: float  # valve command as echoed by the servo amplifier (-1..1)
    solenoid_energised: bool  # shutoff valve solenoid state as read back
    bypass_open: bool  # bypass valves' position switch
    status: int = 0  # I/O node status bits (see STATUS_*)


STATUS_OK = 0
STATUS_WATCHDOG = 1 << 0  # node de-energised the shutoff valve: commands stopped arriving
STATUS_SENSOR_FAULT = 1 << 1  # node flagged a transducer fault
STATUS_OUTPUTS_DISABLED = 1 << 2  # node outputs disabled (not armed at backend level)


@dataclass(frozen=True, slots=True)
class Command:
    """What the supervisor asks of the rig for one period."""

    seq: int
    valve_command: float  # normalised servovalve command, -1..1 (D/A full scale)
    solenoid_energise: bool  # shutoff valve solenoid
    position_setpoint_m: float  # driving-actuator position setpoint


# A sample as a float array: these fields in this order. Booleans are 1.0 / 0.0, seq and status whole numbers.
SAMPLE_FIELDS: tuple[str, ...] = (
    "seq",
    "t_s",
    "p1_Pa",
    "p2_Pa",
    "velocity_m_s",
    "position_m",
    "supply_pressure_Pa",
    "valve_command",
    "solenoid_energised",
    "bypass_open",
    "status",
)
SAMPLE_INDEX: dict[str, int] = {name: i for i, name in enumerate(SAMPLE_FIELDS)}

# A command as a float array. solenoid_energise is 1.0 to energise; anything not above 0.5 (NaN
# included) leaves the solenoid de-energised, so a corrupt value fails safe.
COMMAND_FIELDS: tuple[str, ...] = ("seq", "valve_command", "solenoid_energise", "position_setpoint_m")
COMMAND_INDEX: dict[str, int] = {name: i for i, name in enumerate(COMMAND_FIELDS)}


def sample_into(sample: Sample, out: np.ndarray) -> None:
    """Write ``sample`` into ``out`` in SAMPLE_FIELDS order."""
    out[0] = sample.seq
    out[1] = sample.t_s
    out[2] = sample.p1_Pa
    out[3] = sample.p2_Pa
    out[4] = sample.velocity_m_s
    out[5] = sample.position_m
    out[6] = sample.supply_pressure_Pa
    out[7] = sample.valve_command
    out[8] = 1.0 if sample.solenoid_energised else 0.0
    out[9] = 1.0 if sample.bypass_open else 0.0
    out[10] = sample.status


def sample_from_array(a: np.ndarray) -> Sample:
    """The Sample a SAMPLE_FIELDS array holds."""
    seq, t_s, p1, p2, vel, pos, supply, valve, solenoid, bypass, status = a.tolist()
    return Sample(
        seq=_whole(seq, "sample", "seq"),
        t_s=t_s,
        p1_Pa=p1,
        p2_Pa=p2,
        velocity_m_s=vel,
        position_m=pos,
        supply_pressure_Pa=supply,
        valve_command=valve,
        solenoid_energised=solenoid > 0.5,
        bypass_open=bypass > 0.5,
        status=_whole(status, "sample", "status"),
    )


def command_into(command: Command, out: np.ndarray) -> None:
    """Write ``command`` into ``out`` in COMMAND_FIELDS order."""
    out[0] = command.seq
    out[1] = command.valve_command
    out[2] = 1.0 if command.solenoid_energise else 0.0
    out[3] = command.position_setpoint_m


def command_from_array(a: np.ndarray) -> Command:
    """The Command a COMMAND_FIELDS array holds."""
    seq, valve, solenoid, setpoint = a.tolist()
    return Command(
        seq=_whole(seq, "command", "seq"),
        valve_command=valve,
        solenoid_energise=solenoid > 0.5,
        position_setpoint_m=setpoint,
    )


def _whole(value: float, what: str, name: str) -> int:
    if not math.isfinite(value):
        raise BackendError(f"{what} array: {name} = {value!r}: expected a whole number")
    return int(value)


@dataclass(frozen=True, slots=True)
class BackendHealth:
    """What a backend knows of its own link; counters only grow."""

    ok: bool
    message: str = ""
    frames_rx: int = 0
    frames_tx: int = 0
    dropped: int = 0  # frames dropped: bad checksum, counter, length
    resyncs: int = 0  # serial resynchronisations after garbage
    errors: int = 0  # bus error frames, port errors
    details: Mapping[str, float] = field(default_factory=dict)


class Backend(ABC):
    """A connection to the rig, real or simulated.

    ``paced`` backends deliver samples at the wall-clock rate (hardware); lockstep backends
    compute the next sample when ``read()`` is called (in-process simulator, stepped virtual
    rig), so a run is deterministic and as fast as the machine allows.
    """

    name: str = "backend"
    paced: bool = False
    rate_Hz: float = 1000.0
    has_truth: bool = False  # a simulator: truth_row_into gives the true plant values

    @abstractmethod
    def open(self) -> None:
        """Connect. Raises TransportError with the port or channel in the message."""

    @abstractmethod
    def close(self) -> None:
        """Disconnect, leaving the rig safe (outputs disabled). Safe to call twice."""

    @abstractmethod
    def read(self) -> Sample:
        """The next sample. A paced backend may return the previous one (same seq) if none came."""

    @abstractmethod
    def write(self, command: Command) -> None:
        """Send the command for this period."""

    @abstractmethod
    def arm(self) -> None:
        """Enable the I/O node's outputs (solenoid and valve drive follow commands)."""

    @abstractmethod
    def disarm(self) -> None:
        """Disable the outputs: solenoid off, valve drive zero, whatever is commanded."""

    @abstractmethod
    def health(self) -> BackendHealth:
        """Link health and counters."""

    # The cycle over arrays. These defaults go through read() / write(); a backend that can fill the
    # arrays without building objects overrides them.
    def read_into(self, out: np.ndarray) -> None:
        """Read the next sample (as ``read()``) into ``out`` in SAMPLE_FIELDS order."""
        sample_into(self.read(), out)

    def write_array(self, cmd: np.ndarray) -> None:
        """Send the command for this period (as ``write()``) from a COMMAND_FIELDS array."""
        self.write(command_from_array(cmd))

    def truth_row_into(self, out: np.ndarray) -> bool:
        """Write the true plant values in rig.channels.TRUTH_CHANNELS order into ``out`` and return
        True: a simulator (``has_truth`` True) overrides this. The default: no truth (hardware has
        none), False, ``out`` untouched. Truth is stored apart, never taken for a measurement."""
        return False

    def __enter__(self) -> Backend:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


BackendFactory = Callable[..., Backend]

ENTRY_POINT_GROUP = "rig.backends"

# The distribution's own backends, as pyproject.toml declares them under [project.entry-points."rig.backends"]:
# name -> "module:callable(config, **options) -> Backend". Used when the package runs from a source tree
# that is not installed; an installed package (this one or another) registers its backends as entry
# points, which python-can's interfaces do the same way. Nothing is imported until a backend is chosen.
BUILTIN_BACKENDS: dict[str, str] = {
    "sim": "sim_backend.backend:SimBackend",
    "can-virtual": "sim_backend.virtual_backends:virtual_rig_backend",
    "can": "drivers.can_backend:CanBackend",
    "serial": "drivers.serial_backend:SerialBackend",
    "serial-virtual": "sim_backend.virtual_backends:virtual_serial_backend",
}


ENV_BACKENDS = "RIG_BACKENDS"  # "name=module:callable[;name=module:callable...]": backends not installed


def _registry() -> dict[str, str]:
    """Every backend by name: the built-in table, overridden and extended by installed entry points,
    then by $RIG_BACKENDS (a site's own driver, or a test's, without packaging it; the loop's process
    inherits the variable, so it finds the same backends as the front end)."""
    import os
    from importlib.metadata import entry_points

    table = dict(BUILTIN_BACKENDS)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        table[ep.name] = ep.value
    for item in os.environ.get(ENV_BACKENDS, "").split(";"):
        name, sep, target = item.strip().partition("=")
        if sep and name.strip() and ":" in target:
            table[name.strip()] = target.strip()
    return table


BACKENDS: dict[str, str] = _registry()


def backend_names() -> list[str]:
    return sorted(BACKENDS)


def make_backend(name: str, config: RigConfig, **options: object) -> Backend:
    """Build the backend registered under ``name`` (imported only now)."""
    try:
        target = BACKENDS[name]
    except KeyError:
        raise BackendError(f"unknown backend {name!r} (known: {', '.join(backend_names())})") from None
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendError(f"backend {name!r}: cannot import {module_name}: {exc}") from exc
    factory: BackendFactory = getattr(module, attr)
    return factory(config, **options)
