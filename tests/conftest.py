"""Fixtures shared by the whole test suite: the canonical loops of the scenarios.

The names are stable; other test packages use them.  They are session-scoped because the
loop parameters are immutable (frozen dataclasses) and loading YAML costs time.
"""

from __future__ import annotations

import pytest

from servo_ros.core.config import load_scenario
from servo_ros.core.params import LoopParams


@pytest.fixture(scope='session')
def default_loop() -> LoopParams:
    """The default designed loop (5 Tustin lead stages, integral first), as in ``large_step``."""
    return load_scenario('large_step').loop


@pytest.fixture(scope='session')
def paper_loop() -> LoopParams:
    """The 1979 loop of Wang 1979: ideal PD, R3 neglected, Kg = 356 V/rad (eqs. (14)-(16))."""
    return load_scenario('paper').loop


@pytest.fixture(scope='session')
def conventional_loop() -> LoopParams:
    """The default loop with the conventional gain allocation (Wang 1979, section III)."""
    return load_scenario('conventional').loop
