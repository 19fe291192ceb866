"""What the supervisor asks of a force law: the interface it is typed against, apart from the one law.

The supervisor's compiled cycle (rig.supervisor.kernel) runs rig.control.law.law_step itself on the
arrays a law hands it, so a law is its parameters, state and outputs in that kernel's layout
(rig.control.law K_* / Z_* indices, OUTPUT_NAMES order), plus a Python-level step for callers
outside the cycle (design tools, tests). rig.control.law.AdaptiveForceLaw is the implementation.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ForceLaw(Protocol):
    """A force controller: valve command from force command and measurements, one control period a step."""

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(parameters, state, outputs): the arrays law_step works on, shared (not copies), so the
        compiled cycle and :meth:`reset` see the same state."""
        ...

    def reset(self) -> None:
        """Forget all history (integrator and filters): done whenever the loop is (re)closed."""
        ...

    def step_array(
        self, force_command_N: float, p1_Pa: float, p2_Pa: float, velocity_m_s: float, compensation_on: bool
    ) -> np.ndarray:
        """One period: update the state and return the outputs array (OUTPUT_NAMES order: valve command
        first, -1..1 of rated current) without building an object."""
        ...
