"""The rounding bound of ``2 x^T P f``: checked against the exact value (rational arithmetic)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from numpy.typing import NDArray

from servo_ros.core.rounding import EPS, ETA, dvdt_rounding_bound
from servo_ros.errors import ConfigError

N = 8  # analysis states of the default loop (delta, rate, u_c, 5 lead stages)


def _dvdt(X: NDArray[np.float64], P: NDArray[np.float64], F: NDArray[np.float64]) -> NDArray:
    """As core.lyapunov.dVdt evaluates it."""
    return np.asarray(2.0 * np.einsum('ij,jk,ik->i', X, P, F))


def _exact_errors(X: NDArray, P: NDArray, F: NDArray) -> list[Fraction]:
    """|computed - exact| per row; the exact value in rational arithmetic (no rounding)."""
    got = _dvdt(X, P, F)
    out = []
    for i in range(X.shape[0]):
        x = [Fraction(float(v)) for v in X[i]]
        f = [Fraction(float(v)) for v in F[i]]
        exact = 2 * sum(x[j] * Fraction(float(P[j, k])) * f[k] for j in range(N) for k in range(N))
        out.append(abs(Fraction(float(got[i])) - exact))
    return out


def _case(scale: float, seed: int, rows: int = 40) -> tuple[NDArray, NDArray, NDArray]:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((N, N))
    P = a @ a.T + N * np.eye(N)  # symmetric positive definite, entries O(10)
    A = rng.standard_normal((N, N)) - 2.0 * np.eye(N)
    X = rng.standard_normal((rows, N)) * scale
    F = X @ A.T  # a linear field: f of the same scale as x
    return X, P, F


@pytest.mark.parametrize(
    'scale',
    [1.0, 1e100, 1e-100, 1e-155, 1e-161, 1e-162, 1e-170, 1e-200, 1e-310],
    ids=lambda s: f'{s:g}',
)
def test_bound_holds_against_the_exact_value(scale: float) -> None:
    # 1e-161: V and dV/dt subnormal (the soak's case); 1e-200: products underflow to 0;
    # 1e-310: x itself subnormal
    X, P, F = _case(scale, seed=int(-np.log10(scale)) + 100)
    tol = dvdt_rounding_bound(X, np.abs(P), F)
    err = _exact_errors(X, P, F)
    assert np.all(tol > 0.0)
    assert all(e <= Fraction(float(t)) for e, t in zip(err, tol, strict=True))


def test_bound_holds_for_mixed_magnitudes() -> None:
    # a state with components 1e-310 next to O(1) ones (products underflow inside the sum)
    X, P, F = _case(1.0, seed=7)
    X[:, ::2] *= 1e-310
    F[:, 1::2] *= 1e-300
    tol = dvdt_rounding_bound(X, np.abs(P), F)
    err = _exact_errors(X, P, F)
    assert all(e <= Fraction(float(t)) for e, t in zip(err, tol, strict=True))


def test_the_proportional_bound_alone_fails_where_v_is_subnormal() -> None:
    """The absolute part is needed: without it the bound is 0 and the rounding is not."""
    X, P, F = _case(1e-161, seed=3, rows=200)
    s = np.einsum('ij,jk,ik->i', np.abs(X), np.abs(P), np.abs(F))
    proportional = 4.0 * N * EPS * s  # the monitor's former bound
    err = _exact_errors(X, P, F)
    assert any(e > Fraction(float(t)) for e, t in zip(err, proportional, strict=True))
    assert np.all(proportional == 0.0)


def test_normal_range_is_the_relative_bound() -> None:
    # above the underflow range the absolute part is invisible: tol = (n^2 + 2) eps s
    X, P, F = _case(1.0, seed=11)
    s = np.einsum('ij,jk,ik->i', np.abs(X), np.abs(P), np.abs(F))
    tol = dvdt_rounding_bound(X, np.abs(P), F)
    np.testing.assert_allclose(tol, (N * N + 2) * EPS * s, rtol=1e-12)


def test_floor_is_tied_to_the_subnormal_spacing() -> None:
    # x = f = 0: nothing to round, the bound is the absolute part 2 n^2 eta (1 + max|P|)
    P = np.eye(N) * 3.0
    tol = dvdt_rounding_bound(np.zeros((1, N)), P, np.zeros((1, N)))
    assert tol[0] == 2.0 * N * N * ETA * 4.0
    assert tol[0] < 1e-320  # a few hundred subnormal ulps: no physical derivative is hidden


def test_the_monitors_underflowing_state() -> None:
    """The settled large_step state scaled to V ~ 1e-322 (what a long run reaches)."""
    from servo_ros.core.certify import PMethod, loop_lyapunov
    from servo_ros.core.config import load_scenario
    from servo_ros.core.loop import LoopModel
    from servo_ros.core.simulate import simulate

    scn = load_scenario('large_step', duration=2.0)
    loop = scn.loop
    lyap, model = loop_lyapunov(loop, PMethod.EQ26), LoopModel(loop)
    tr = simulate(loop, theta0=scn.theta0, omega0=scn.omega0, profile=scn.profile, duration=2.0)
    x = tr.x[-1] / np.max(np.abs(tr.x[-1]))
    X = np.vstack([x * s for s in np.geomspace(1e-160, 1e-162, 300)])
    F = model.field(X)
    dv = lyap.dVdt(X, lambda _x: F)
    tol = dvdt_rounding_bound(X, np.abs(lyap.P), F)
    assert np.any(dv > 0.0)  # the rounding does produce positive values here
    assert np.all(dv <= tol)
    assert np.all(tol < 1e-300)


def test_shapes_are_checked() -> None:
    with pytest.raises(ConfigError, match='abs_p'):
        dvdt_rounding_bound(np.zeros((1, 3)), np.zeros((3, 2)), np.zeros((1, 3)))
    with pytest.raises(ConfigError, match='X'):
        dvdt_rounding_bound(np.zeros((1, 2)), np.zeros((3, 3)), np.zeros((1, 3)))
    with pytest.raises(ConfigError, match='F'):
        dvdt_rounding_bound(np.zeros((2, 3)), np.zeros((3, 3)), np.zeros((1, 3)))
    one = dvdt_rounding_bound(np.ones(3), np.eye(3), np.ones(3))  # a single state
    assert one.shape == (1,)
