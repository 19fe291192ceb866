"""The in-process simulated rig as a backend: lockstep, deterministic, as fast as the machine allows.

``read()`` returns the sample of the present instant; ``write()`` applies the command and advances
the twin by one control period, so each cycle carries the one-period computation delay a real
1 kHz controller has. ``read_into`` / ``write_array`` / ``truth_row_into`` do the same over arrays
with the compiled I/O node (sim_backend.io_node), creating no Python object per cycle.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from rig.backend import Backend, BackendHealth, Command, Sample
from rig.config import RigConfig
from rig.errors import BackendError
from sim_backend.faults import Fault, fault_schedule
from sim_backend.simulated_rig import SimulatedRig


class SimBackend(Backend):
    name = "sim"
    paced = False
    has_truth = True

    def __init_subclass__(cls, **kwargs: object) -> None:
        """A subclass that changes read(), write() or truth() (a test's failing link, a recorder of
        commands) keeps that change in the array cycle: unless it also overrides the matching array
        method, that method goes through the objects, as Backend's default does."""
        super().__init_subclass__(**kwargs)
        pairs = (("read", "read_into"), ("write", "write_array"), ("truth", "truth_row_into"))
        for obj, arr in pairs:
            if getattr(cls, obj) is not getattr(SimBackend, obj) and getattr(cls, arr) is getattr(SimBackend, arr):
                setattr(cls, arr, getattr(Backend, arr))

    def __init__(
        self,
        config: RigConfig,
        seed: int | None = None,
        faults: Iterable[Fault] = (),
        substep_factor: int = 1,
        watchdog_periods: int = 0,
        **_: object,
    ) -> None:
        self.config = config
        self.rate_Hz = config.control.rate_Hz
        self.rig = SimulatedRig(
            config, seed=seed, faults=faults, substep_factor=substep_factor, watchdog_periods=watchdog_periods
        )
        self._open = False
        self._rx = 0
        self._tx = 0

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        if self._open:
            self.rig.outputs_enabled = False
        self._open = False

    def _check_open(self) -> None:
        if not self._open:
            raise BackendError("simulated rig: not open (call open() first)")

    def read(self) -> Sample:
        self._check_open()
        self._rx += 1
        return self.rig.sample

    def write(self, command: Command) -> None:
        self._check_open()
        self._tx += 1
        self.rig.step(command)

    def read_into(self, out: np.ndarray) -> None:
        self._check_open()
        self._rx += 1
        self.rig.copy_sample_into(out)

    def write_array(self, cmd: np.ndarray) -> None:
        self._check_open()
        self._tx += 1
        self.rig.step_array(cmd)

    def arm(self) -> None:
        self._check_open()
        self.rig.outputs_enabled = True

    def disarm(self) -> None:
        self.rig.outputs_enabled = False

    def health(self) -> BackendHealth:
        ok = self._open and not self.rig.comm_lost()
        return BackendHealth(
            ok=ok,
            message="" if ok else ("communication lost" if self._open else "closed"),
            frames_rx=self._rx,
            frames_tx=self._tx,
            details={"substeps": float(self.rig.last_substeps), "sim_time_s": self.rig.t_s},
        )

    def inject(self, fault: Fault | Mapping[str, Any]) -> None:
        self.rig.inject(fault)

    def fault_schedule(self) -> tuple[float, list[tuple[float, str, dict[str, object]]]]:
        """The simulator's time now and every fault given so far (start, description, fields)."""
        return self.rig.t_s, fault_schedule(self.rig.faults)

    def truth(self) -> Mapping[str, float]:
        return self.rig.truth()

    def truth_row(self) -> np.ndarray:
        return self.rig.truth_row()

    def truth_row_into(self, out: np.ndarray) -> bool:
        self.rig.truth_into(out)
        return True
