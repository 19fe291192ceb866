"""Tests that need the twin's figures get them as a user does: a procedure run through the run engine
(rig.api) on the simulated rig, and its log analysed by the report's code (rig.report.metrics)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import rig.api
from rig.config import RigConfig
from rig.logs import open_log
from rig.report.metrics import analyse_log
from rig.session.status import RunStatus


def disturbance_procedure(
    name: str, cases: list[tuple[float, float, float, bool, int]], *, ramp_s: float = 0.5, settle_s: float = 1.0
) -> str:
    """A procedure of disturbance cases (force N, amplitude m, frequency Hz, compensation, cycles), each
    as a ramp to its force, a settle, and the disturbance (one cycle of taper in and out) named
    ``case <k>``: the cases of section 6 as the paper runs them."""
    lines = [f'[procedure]\nname = "{name}"\n']
    for k, (force, amp, freq, comp, cycles) in enumerate(cases):
        lines.append(f'[[segment]]\nkind = "ramp"\nname = "ramp {k}"\nforce_N = {force!r}\nduration_s = {ramp_s!r}\n')
        lines.append(f'[[segment]]\nkind = "hold"\nname = "settle {k}"\nduration_s = {settle_s!r}\n')
        lines.append(
            f'[[segment]]\nkind = "sine_disturbance"\nname = "case {k}"\namplitude_m = {amp!r}\n'
            f"frequency_Hz = {freq!r}\ncycles = {cycles}\ntaper_cycles = 1.0\n"
            f"speed_compensation = {'true' if comp else 'false'}\n"
        )
    lines.append('[[segment]]\nkind = "ramp"\nname = "back to 0"\nforce_N = 0.0\nduration_s = 0.5\n')
    return "\n".join(lines)


def run_text(
    tmp: Path, text: str, config: RigConfig, *, name: str = "case", **backend_options: Any
) -> rig.api.TestResult:
    """Run a procedure given as TOML text on the simulated rig (``backend_options``: seed, substep_factor)."""
    path = tmp / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    result = rig.api.run(path, config=config, out=tmp / "logs", backend_options=backend_options)
    assert result.status is RunStatus.COMPLETED, result.reason
    return result


def segment_figures(log: Path) -> dict[str, dict[str, Any]]:
    """The report's figures of each segment of a log, by segment name."""
    with open_log(log) as opened:
        test = analyse_log(opened, log, "", log.stem)
    return {sr.span.name: sr.figures for sr in test.spans}


def channel(log: Path, name: str, *, truth: bool = False) -> Any:
    with open_log(log) as opened:
        return (opened.truth if truth else opened.channels)[name].values.copy()
