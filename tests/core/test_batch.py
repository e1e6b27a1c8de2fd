"""Tests of the vectorised simulations (servo_ros.core.batch)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
from numpy.typing import NDArray

from servo_ros.core.batch import integrate_field, simulate_batch
from servo_ros.core.loop import LoopModel
from servo_ros.core.params import Discretization, IntegralForm, LoopParams
from servo_ros.core.simulate import settle_time, simulate
from servo_ros.errors import ConfigError

F64 = NDArray[np.float64]

THETA0 = np.array([math.radians(0.5), -0.02, 1e-3, 0.05, 0.0])
OMEGA0 = np.array([0.0, 0.35, -0.1, 0.0, 0.0])


def _variant(base: LoopParams, name: str) -> LoopParams:
    if name.endswith('+delay'):
        base = replace(base, computation_delay=True)
    if 'r3' in name:
        base = replace(base, integral=replace(base.integral, form=IntegralForm.R3_NEGLECTED))
    if 'full' in name:
        base = replace(base, integral=replace(base.integral, form=IntegralForm.FULL))
    if 'zoh' in name:
        base = replace(base, discretization=Discretization.ZOH)
    return base


CASES = [
    ('default', 'lead-full'),
    ('default', 'lead-full+delay'),
    ('default', 'lead-r3'),
    ('default', 'lead-zoh'),
    ('paper', 'pd-r3'),
    ('paper', 'pd-r3+delay'),
    ('paper', 'pd-full'),
    ('conventional', 'conventional'),
]


@pytest.mark.parametrize(('loop', 'name'), CASES)
def test_batch_equals_simulate(loop: str, name: str, request: pytest.FixtureRequest) -> None:
    params = _variant(request.getfixturevalue(f'{loop}_loop'), name)
    duration = 0.6
    seen: list[tuple[F64, F64]] = []
    res = simulate_batch(
        params, THETA0, OMEGA0, duration=duration,
        trace=lambda k, th, om: seen.append((th.copy(), om.copy())),
    )  # fmt: skip
    h = params.sample_period
    n = round(duration / h)
    assert res.steps == n
    assert len(seen) == n
    th_hist = np.array([s[0] for s in seen])
    om_hist = np.array([s[1] for s in seen])
    for i in range(THETA0.size):
        # one more sample gives the state after the last step (the batch's final state)
        tr = simulate(params, theta0=THETA0[i], omega0=OMEGA0[i], duration=duration + h)
        # same arithmetic in the same order, vectorised: equal to 1e-12 rad at every sample
        np.testing.assert_allclose(th_hist[:, i], tr.theta[:-1], rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(om_hist[:, i], tr.omega[:-1], rtol=0.0, atol=1e-12)
        assert res.theta[i] == pytest.approx(tr.theta[-1], abs=1e-12)
        assert res.omega[i] == pytest.approx(tr.omega[-1], abs=1e-12)
        assert res.max_abs_theta[i] == pytest.approx(np.max(np.abs(tr.theta[:-1])), abs=1e-12)
    np.testing.assert_array_equal(res.theta0, THETA0)
    np.testing.assert_array_equal(res.omega0, OMEGA0)


def test_batch_settle_time_equals_simulate(default_loop: LoopParams) -> None:
    th0 = np.array([math.radians(0.5), -math.radians(0.3), 0.0])
    om0 = np.array([0.0, 0.1, 0.0])
    duration = 3.0
    res = simulate_batch(default_loop, th0, om0, duration=duration)
    assert res.converged.all()
    for i in range(th0.size):
        tr = simulate(default_loop, theta0=th0[i], omega0=om0[i], duration=duration)
        ts = settle_time(tr.t, tr.error)
        assert ts is not None
        assert res.settle_time[i] == pytest.approx(ts, abs=1e-12)
    assert res.settle_time[2] == 0.0  # never outside the band


def test_batch_non_convergence_and_band(conventional_loop: LoopParams) -> None:
    res = simulate_batch(
        conventional_loop, np.array([math.radians(0.5)]), np.zeros(1), duration=2.0
    )
    assert not res.converged[0]
    assert math.isnan(res.settle_time[0])
    # a band wider than anything seen: settled from the start
    wide = simulate_batch(conventional_loop, np.array([1e-3]), np.zeros(1), duration=0.1, band=1.0)
    assert wide.converged[0]
    assert wide.settle_time[0] == 0.0


def test_batch_rejects_mismatched_inputs(default_loop: LoopParams) -> None:
    with pytest.raises(ConfigError, match='theta0 has 2 values but omega0 has 3'):
        simulate_batch(default_loop, np.zeros(2), np.zeros(3), duration=0.1)
    with pytest.raises(ConfigError, match="'duration'"):
        simulate_batch(default_loop, np.zeros(2), np.zeros(2), duration=0.0)


def _rk4_polynomial(M: F64) -> F64:
    """Stability function of classical RK4 on x' = A x: sum_{k<=4} (dt A)^k/k!, M = dt A."""
    out = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 5):
        term = term @ M / k
        out = out + term
    return out


def test_rk4_on_a_linear_field_is_the_rk4_polynomial(paper_loop: LoopParams) -> None:
    model = LoopModel(paper_loop)
    A = model.linear_matrix()
    X0 = np.array([[3.1, 0.0, 0.0], [0.0, 3.5, 0.0], [1.0, -1.0, 2.0]])
    dt, duration = 0.01, 1.0
    X, hist = integrate_field(lambda X: model.field(X, linear=True), X0, duration=duration, dt=dt)
    assert hist is None
    R = np.linalg.matrix_power(_rk4_polynomial(dt * A), round(duration / dt))
    # one RK4 step on a linear field is exactly R(dt A) x: only rounding differs
    np.testing.assert_allclose(X, X0 @ R.T, rtol=0.0, atol=1e-12 * np.max(np.abs(X0)))


def test_rk4_is_fourth_order(paper_loop: LoopParams) -> None:
    model = LoopModel(paper_loop)
    A = model.linear_matrix()
    X0 = np.array([[3.1, 0.0, 0.0]])
    exact = X0 @ scipy.linalg.expm(A * 1.0).T
    errs = []
    for dt in (0.02, 0.01, 0.005):
        X, _ = integrate_field(lambda X: model.field(X, linear=True), X0, duration=1.0, dt=dt)
        errs.append(float(np.max(np.abs(X - exact))))
    # global error C dt^4: halving dt divides it by 2^4 = 16 in the asymptotic range
    # (dt |lambda| = 0.38 .. 0.09 here, so allow 14 .. 20)
    for e1, e2 in itertools.pairwise(errs):
        assert 14.0 < e1 / e2 < 20.0


def test_integrate_field_history(paper_loop: LoopParams) -> None:
    model = LoopModel(paper_loop)
    X0 = np.array([[3.1, 0.0, 0.0], [-1.0, 0.5, 0.0]])
    X, hist = integrate_field(model.field, X0, duration=0.1, dt=1e-3, every=10)
    assert hist is not None
    assert hist.shape == (11, 2, 3)
    np.testing.assert_array_equal(hist[0], X0)
    np.testing.assert_array_equal(hist[-1], X)
    with pytest.raises(ConfigError, match="'dt'"):
        integrate_field(model.field, X0, duration=1.0, dt=0.0)
    with pytest.raises(ConfigError, match="'duration'"):
        integrate_field(model.field, X0, duration=-1.0, dt=1e-3)


def test_continuous_and_sampled_loops_agree_on_the_large_step(paper_loop: LoopParams) -> None:
    # the sampled loop (h = 1 ms) and RK4 of the switched field (dt = 0.1 ms) from the
    # switch-on state: both return to zero and agree to O(h)
    model = LoopModel(paper_loop)
    x0 = np.array([[paper_loop.effective_kg * math.radians(0.5), 0.0, 0.0]])
    _, hist = integrate_field(model.field, x0, duration=1.0, dt=1e-4, every=10)
    assert hist is not None
    tr = simulate(paper_loop, theta0=math.radians(0.5), duration=1.0 + 1e-3)
    x1_sampled = tr.x[:, 0]
    x1_cont = hist[:, 0, 0]
    # the holds lag the sampled loop by at most one sample h (see test_analysis), so x1
    # differs by at most h max|dx1/dt| = h 35.6 max|x2| (= 0.024 V here; measured 0.012 V)
    lag_bound = paper_loop.sample_period * 35.6 * np.max(np.abs(tr.x[:, 1]))
    assert np.max(np.abs(x1_sampled - x1_cont)) <= lag_bound
    assert abs(x1_cont[-1]) < 0.01 * x0[0, 0]
    assert abs(x1_sampled[-1]) < 0.01 * x0[0, 0]
