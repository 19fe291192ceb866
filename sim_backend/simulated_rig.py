"""The simulated demonstrator: the compiled I/O node and plant, owned and stepped one period at a time.

``SimulatedRig`` holds the arrays sim_backend.io_node steps (plant state and inputs, parameters,
the node's memory, the fault table, the seeded noise block, the latest sample) and offers them two
ways: ``step_array(cmd)`` / ``sample_array`` / ``truth_into(out)``, which create no Python object,
and ``step(command) -> Sample`` / ``sample`` / ``truth_row()``, built from the same arrays. A run is
deterministic for a given seed.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from rig.backend import COMMAND_FIELDS, SAMPLE_FIELDS, Command, Sample, command_into, sample_from_array
from rig.channels import TRUTH_CHANNELS
from rig.config import RigConfig
from rig.plant.params import plant_params
from rig.plant.physics import N_STATES, initial_state
from sim_backend.faults import Fault, fault_table
from sim_backend.io_node import (
    M_ENABLED,
    M_NOISE_ROW,
    M_SEQ,
    M_SUBSTEPS,
    M_T,
    Q_DELAY,
    Q_MARGIN,
    Q_N_SUB_MIN,
    Q_PERIOD,
    copy_into,
    initial_inputs,
    initial_memory,
    node_measure,
    node_params,
    node_step,
    truth_into,
)
from sim_backend.sensors import NoiseBlocks


class SimulatedRig:
    """The digital twin of the paper's demonstrator (section 4), stepped at the control rate."""

    def __init__(
        self,
        config: RigConfig,
        seed: int | None = None,
        faults: Iterable[Fault] = (),
        substep_factor: int = 1,
        watchdog_periods: int = 0,
    ) -> None:
        self.config = config
        self.seed = config.simulation.seed if seed is None else seed
        self.watchdog_periods = watchdog_periods
        self.params = plant_params(config)
        self.node_params = node_params(config, substep_factor, watchdog_periods)
        q = self.node_params
        self.period_s = float(q[Q_PERIOD])
        self.delay_s = float(q[Q_DELAY])
        self.n_sub_min = int(q[Q_N_SUB_MIN])
        self.margin = float(q[Q_MARGIN])
        self.x = initial_state(self.params)
        self.inputs = initial_inputs()
        self.u = self.inputs[1]  # the inputs applied now (a view)
        self._work = np.empty((5, N_STATES))
        self.memory = initial_memory(q)
        self._faults: list[Fault] = list(faults)
        self._fault_table = fault_table(self._faults)
        self._noise = NoiseBlocks(self.seed)
        self.sample_array = np.zeros(len(SAMPLE_FIELDS))
        self._cmd = np.zeros(len(COMMAND_FIELDS))
        node_measure(self.x, q, self.memory, self._fault_table, self._noise.rows, self.sample_array)
        if self.memory[M_NOISE_ROW] >= self._noise.rows.shape[0]:
            self._refill_noise()
        self._sample: Sample | None = None

    # -- state the owners read --------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return float(self.memory[M_T])

    @property
    def seq(self) -> int:
        return int(self.memory[M_SEQ])

    @property
    def last_substeps(self) -> int:
        return int(self.memory[M_SUBSTEPS])

    @property
    def outputs_enabled(self) -> bool:
        return bool(self.memory[M_ENABLED] > 0.5)

    @outputs_enabled.setter
    def outputs_enabled(self, enabled: bool) -> None:
        self.memory[M_ENABLED] = 1.0 if enabled else 0.0

    @property
    def sample(self) -> Sample:
        """The node's latest sample (built from ``sample_array`` once per period, when asked)."""
        if self._sample is None:
            self._sample = sample_from_array(self.sample_array)
        return self._sample

    # -- faults -----------------------------------------------------------------------------------
    @property
    def faults(self) -> tuple[Fault, ...]:
        return tuple(self._faults)

    def inject(self, fault: Fault | Mapping[str, Any]) -> None:
        """Schedule one more fault (it acts from its start time on); a mapping is a Fault's fields
        (as a front end sends it to a loop in another process)."""
        if not isinstance(fault, Fault):
            fault = Fault(**dict(fault))
        self._faults.append(fault)
        self._fault_table = fault_table(self._faults)

    def comm_lost(self) -> bool:
        t = self.t_s
        return any(f.kind == "comm_loss" and f.active(t) for f in self._faults)

    # -- stepping ---------------------------------------------------------------------------------
    def step_array(self, cmd: np.ndarray, fresh: bool = True) -> None:
        """Apply ``cmd`` (rig.backend.COMMAND_FIELDS order; ``fresh`` False: nothing arrived this
        period), advance one period and sample into ``sample_array``. Creates no Python object."""
        if node_step(
            self.x,
            self.inputs,
            self._work,
            self.params,
            self.node_params,
            self.memory,
            self._fault_table,
            self._noise.rows,
            cmd,
            fresh,
            self.sample_array,
        ):
            self._refill_noise()
        self._sample = None

    def _refill_noise(self) -> None:
        self._noise.refill()
        self.memory[M_NOISE_ROW] = 0.0

    def step(self, command: Command | None) -> Sample:
        """Apply ``command`` (None: nothing arrived this period), advance one period, sample."""
        if command is not None:
            command_into(command, self._cmd)
        self.step_array(self._cmd, command is not None)
        return self.sample

    # -- truth ------------------------------------------------------------------------------------
    def truth_into(self, out: np.ndarray) -> None:
        """True plant values in rig.channels.TRUTH_CHANNELS order, into ``out``."""
        truth_into(self.x, self.u, self.params, out)

    def truth_row(self) -> np.ndarray:
        """True plant values in rig.channels.TRUTH_CHANNELS order (a new array)."""
        out = np.empty(len(TRUTH_CHANNELS))
        self.truth_into(out)
        return out

    def truth(self) -> dict[str, float]:
        return {c.name: float(v) for c, v in zip(TRUTH_CHANNELS, self.truth_row(), strict=True)}

    def copy_sample_into(self, out: np.ndarray) -> None:
        """The latest sample, into ``out`` (SAMPLE_FIELDS order)."""
        copy_into(self.sample_array, out)
