"""The [simulation] table: the simulated rig's seed and integration (sim_backend, rig.plant)."""

from __future__ import annotations

from dataclasses import dataclass

from rig.config.schema import q

MAX_SEED = 2**63 - 1  # numpy's generators take any integer; the log stores it as a signed 64-bit one


@dataclass(frozen=True)
class Simulation:
    seed: int = q("", "Seed of the noise generator (an integer)", 0, MAX_SEED)
    substeps: int = q("", "Minimum integration substeps per control period", 1, 1000)
    stability_margin: float = q("", "Largest |eigenvalue| * substep allowed before adding substeps", 0.1, 2.7)
    command_delay_s: float = q("s", "From sampling to the new command reaching the valve (I/O latency)", 0.0, 0.01)
    integrator: str = q(
        "",
        "Period step: rk4 (every state by RK4) or split (RK4 without the transducers, their filters solved "
        "exactly: about 3x cheaper, docs/twin.md)",
        choices=("rk4", "split"),
        default="rk4",
    )
