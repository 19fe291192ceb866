"""Shared fixtures: the demonstrator's configuration."""

from __future__ import annotations

import pytest
from hypothesis import settings

from rig.config import RigConfig, load_config

# Compiled (numba) functions load on their first call: no per-example deadline, the suite's own
# time is what is budgeted. Tests never depend on timing.
settings.register_profile("rig", deadline=None)
settings.load_profile("rig")


@pytest.fixture(scope="session")
def cfg() -> RigConfig:
    return load_config()


@pytest.fixture(scope="session")
def quiet_cfg(cfg: RigConfig) -> RigConfig:
    """The demonstrator without transducer noise, for exact physical checks."""
    return cfg.replace(sensors={"pressure_noise_Pa": 0.0, "velocity_noise_m_s": 0.0, "position_noise_m": 0.0})


@pytest.fixture(autouse=True)
def _close_supervisors():
    """A supervisor a test left open is closed after it: its loop and pump threads end, its shared
    memory is removed, and no thread of one test runs on into the next."""
    yield
    from rig.supervisor.frontend import close_all

    close_all()
