"""Tests of the offline simulation (servo_ros.core.simulate)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.typing import NDArray

from servo_ros.core.config import load_scenario
from servo_ros.core.params import LoopParams
from servo_ros.core.reference import Profile, ProfileKind
from servo_ros.core.simulate import ARCSEC, SETTLE_BAND, Trajectory, settle_time, simulate
from servo_ros.errors import ConfigError

THETA0 = math.radians(0.5)  # Wang 1979 section V: 0.5 deg at switch-on


@pytest.fixture(scope='module')
def large_step(default_loop: LoopParams) -> Trajectory:
    return simulate(default_loop, theta0=THETA0, duration=3.0)


@pytest.fixture(scope='module')
def conventional(conventional_loop: LoopParams) -> Trajectory:
    return simulate(conventional_loop, theta0=THETA0, duration=10.0)


def test_simulation_is_deterministic(default_loop: LoopParams) -> None:
    a = simulate(default_loop, theta0=0.01, omega0=-0.1, duration=0.5)
    b = simulate(default_loop, theta0=0.01, omega0=-0.1, duration=0.5)
    for f in dataclasses.fields(Trajectory):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))


def test_sample_grid_and_shapes(default_loop: LoopParams) -> None:
    tr = simulate(default_loop, theta0=0.0, duration=0.25)
    h = default_loop.sample_period
    assert tr.steps == round(0.25 / h) == 250
    np.testing.assert_array_equal(tr.t, np.arange(250) * h)
    assert tr.lead.shape == (250, default_loop.derivative.lead_stages)
    assert tr.x.shape == (250, default_loop.n_states)
    # from rest at zero with a zero reference nothing ever moves
    assert np.all(tr.theta == 0.0)
    assert np.all(tr.drive == 0.0)


def test_lockstep_protocol(default_loop: LoopParams) -> None:
    # the command computed from the state at t_k is held over [t_k, t_k+1): the plant update
    # is the exact double integrator with the (saturated) applied drive
    tr = simulate(default_loop, theta0=THETA0, omega0=0.1, duration=0.5)
    h, b = default_loop.sample_period, default_loop.plant.km_over_j
    lim = default_loop.plant.drive_limit
    np.testing.assert_array_equal(tr.applied, np.clip(tr.drive, -lim, lim))
    acc = b * tr.applied[:-1]
    np.testing.assert_array_equal(tr.omega[1:], tr.omega[:-1] + h * acc)
    np.testing.assert_array_equal(
        tr.theta[1:], tr.theta[:-1] + h * tr.omega[:-1] + 0.5 * h * h * acc
    )
    np.testing.assert_array_equal(tr.drive, -tr.u2)
    # analysis coordinates, Wang 1979 eq. (13) in error form
    np.testing.assert_allclose(tr.x[:, 0], default_loop.effective_kg * tr.error, rtol=1e-15)
    np.testing.assert_allclose(tr.x[:, 1], 10.0 * tr.omega, rtol=1e-15)
    np.testing.assert_array_equal(tr.x[:, 2], tr.u_c)
    np.testing.assert_array_equal(tr.x[:, 3:], tr.lead)


def test_large_step_converges_with_the_integral_stage_saturating_first(
    large_step: Trajectory, default_loop: LoopParams
) -> None:
    tr = large_step
    ts = settle_time(tr.t, tr.error)
    assert ts is not None
    assert 0.5 < ts < 2.0  # computed 1.207 s for the default loop
    # Wang 1979's allocation claim: the integral correction saturates, the amplifier never
    assert tr.int_sat.any()
    assert tr.int_sat[0]
    assert not tr.amp_sat.any()
    assert tr.saturation_events() == {'amplifier': 0, 'integral': 1, 'power': 0}
    # ... and the power stage gives full torque from the first instant
    assert tr.applied[0] == -default_loop.plant.drive_limit
    assert np.max(np.abs(tr.u2)) == 6.0
    assert np.max(np.abs(tr.error[tr.t >= ts])) <= SETTLE_BAND


def test_conventional_allocation_saturates_the_amplifier_and_does_not_converge(
    conventional: Trajectory,
) -> None:
    tr = conventional
    assert settle_time(tr.t, tr.error) is None
    # Wang 1979 sec. III: with all gain in the amplifier the amplifier saturates first ...
    assert tr.amp_sat[0]
    assert not tr.int_sat.any()
    # ... the effective loop gain collapses and the table never returns to zero
    assert np.max(np.abs(tr.error[-1000:])) > 1000 * ARCSEC
    assert tr.saturated_samples()['amplifier'] > tr.steps // 2


def _e(*values: float) -> NDArray[np.float64]:
    return np.array(values, dtype=np.float64)


def test_settle_time_semantics() -> None:
    t = np.arange(6, dtype=np.float64) * 0.1
    b = SETTLE_BAND
    # ends outside -> None (a run that ends outside has not settled)
    assert settle_time(t, _e(0, 0, 0, 0, 0, 2 * b)) is None
    # never outside -> the first sample
    assert settle_time(t, np.zeros(6, dtype=np.float64)) == 0.0
    # last exit from the band at index 2 -> settled at t[3]
    assert settle_time(t, _e(5 * b, -b * 3, 2 * b, 0.5 * b, -b, 0.0)) == pytest.approx(0.3)
    # the band edge counts as inside
    assert settle_time(t, _e(3 * b, b, -b, b, -b, b)) == pytest.approx(0.1)
    # non-finite errors never settle
    assert settle_time(t, _e(0, 0, math.nan, 0, 0, 0)) is None
    # a custom band
    assert settle_time(t, _e(0.5, 0.2, 0.05, 0.0, 0, 0), band=0.1) == pytest.approx(0.2)


def test_tracking_uses_the_profile(default_loop: LoopParams) -> None:
    prof = Profile(kind=ProfileKind.SINE, amplitude=1e-3, frequency=0.5)
    tr = simulate(default_loop, theta0=0.0, profile=prof, duration=1.0)
    ref = np.array([prof.sample(float(t)) for t in tr.t])
    np.testing.assert_array_equal(tr.theta_ref, ref[:, 0])
    np.testing.assert_allclose(tr.x[:, 1], 10.0 * (tr.omega - ref[:, 1]), rtol=1e-12, atol=1e-15)


def test_paper_scenario_switch_on_is_clamped(paper_loop: LoopParams) -> None:
    # Wang 1979 sec. V: x0 = (3.1, 0, 0) lies above the switching line: clamped at once
    tr = simulate(paper_loop, theta0=THETA0, duration=2.0)
    assert tr.x[0, 0] == pytest.approx(3.1, abs=0.05)  # printed 3.1 (1 decimal)
    assert tr.int_sat[0]
    assert settle_time(tr.t, tr.error) is not None


def test_every_scenario_simulates() -> None:
    for name in ('default', 'fast_start', 'sine_tracking'):
        s = load_scenario(name, duration=0.2)
        tr = simulate(s.loop, theta0=s.theta0, omega0=s.omega0, profile=s.profile, duration=0.2)
        assert tr.steps == 200
        assert np.all(np.isfinite(tr.theta))


def test_bad_duration_is_a_config_error(default_loop: LoopParams) -> None:
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ConfigError, match="'duration'"):
            simulate(default_loop, theta0=0.0, duration=bad)
