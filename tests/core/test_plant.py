"""Tests of the sampled turntable (servo_ros.core.plant)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from servo_ros.core.params import PlantParams
from servo_ros.core.plant import Plant, PlantState
from servo_ros.errors import ConfigError

EPS = np.finfo(np.float64).eps


def test_double_integrator_is_exact_with_dyadic_numbers() -> None:
    # every value is a short binary fraction, so both the recursion and the closed form
    # theta0 + w0 t + b u t^2/2 are computed without any rounding: equality is exact
    h = 2.0**-10
    params = PlantParams(km_over_j=0.5, drive_limit=8.0)
    plant = Plant(params, h, PlantState(theta=0.25, omega=-0.5))
    u = 3.0
    for k in range(1, 257):
        applied = plant.step(u)
        assert applied == u
        t = k * h
        assert plant.theta == 0.25 - 0.5 * t + 0.5 * 0.5 * u * t * t
        assert plant.omega == -0.5 + 0.5 * u * t


@pytest.mark.parametrize('u', [2.5, -1.3, 0.0, 6.0])
def test_double_integrator_is_exact_for_constant_drive(u: float) -> None:
    # Wang 1979 eq. (2)-(3): theta'' = (Km/J) u; for a held u the update is the exact solution
    # theta(t) = theta0 + w0 t + b u t^2/2 at every sample.  Tolerance: sample k has been
    # reached by k additions of rounded terms, so rel 4 k eps (about 1e-15 at k = 10)
    h = 1e-3
    params = PlantParams()
    b = params.km_over_j
    theta0, w0 = 0.0087, 0.35
    plant = Plant(params, h, PlantState(theta0, w0))
    for k in range(1, 2001):
        plant.step(u)
        t = k * h
        theta = theta0 + w0 * t + 0.5 * b * u * t * t
        omega = w0 + b * u * t
        assert abs(plant.theta - theta) <= 4 * k * EPS * (
            theta0 + w0 * t + 0.5 * b * abs(u) * t * t
        )
        assert abs(plant.omega - omega) <= 4 * k * EPS * (w0 + b * abs(u) * t)


def test_drive_saturates_at_the_power_stage_limit() -> None:
    params = PlantParams(km_over_j=0.46, drive_limit=6.0)
    h = 1e-3
    for cmd, applied in [(7.5, 6.0), (-100.0, -6.0), (6.0, 6.0), (-5.999, -5.999), (0.3, 0.3)]:
        plant = Plant(params, h, PlantState())
        assert plant.saturate(cmd) == applied
        assert plant.step(cmd) == applied
        # the acceleration is that of the applied drive
        assert plant.omega == pytest.approx(h * 0.46 * applied, rel=1e-15)
        assert plant.theta == pytest.approx(0.5 * h * h * 0.46 * applied, rel=1e-15)


def test_full_drive_gives_the_printed_acceleration() -> None:
    # Wang 1979 eq. (10): 2.76 rad/s^2 at the 6 V clamp
    plant = Plant(PlantParams(), 1e-3, PlantState())
    for _ in range(1000):
        plant.step(50.0)
    assert plant.omega == pytest.approx(2.76 * 1.0, rel=1e-12)
    assert plant.theta == pytest.approx(0.5 * 2.76 * 1.0, rel=1e-12)


def test_state_round_trip_and_validation() -> None:
    plant = Plant(PlantParams(), 1e-3, PlantState(theta=0.1, omega=-0.2))
    assert plant.state == PlantState(0.1, -0.2)
    plant.step(1.0)
    s = plant.state
    assert (s.theta, s.omega) == (plant.theta, plant.omega)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.theta = 0.0  # type: ignore[misc]
    for bad in (math.nan, math.inf):
        with pytest.raises(ConfigError, match="'theta'"):
            PlantState(theta=bad)
        with pytest.raises(ConfigError, match="'omega'"):
            PlantState(omega=bad)
    with pytest.raises(ConfigError, match="'sample_period'"):
        Plant(PlantParams(), 0.0, PlantState())
