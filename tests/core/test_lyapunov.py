"""Tests of the generic Lyapunov tools (servo_ros.core.lyapunov)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg
from numpy.typing import NDArray

from servo_ros.core import wang1979 as w
from servo_ros.core.lyapunov import (
    LyapunovFunction,
    V,
    dVdt,
    linear_residual,
    lyapunov_P,
    modal_decomposition,
    modal_P,
)
from servo_ros.errors import ConfigError, DesignError


def _stable(n: int, seed: int) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    shift = float(np.max(np.linalg.eigvals(M).real)) + 0.5
    return np.asarray(M - shift * np.eye(n), dtype=np.float64)


@pytest.mark.parametrize('normalize', ['first_row', 'unit'])
@pytest.mark.parametrize(
    'A', [w.A_PRINTED, _stable(5, 1), _stable(8, 2)], ids=['wang', 'n5', 'n8']
)
def test_modal_p_identity_eq24(A: np.ndarray, normalize: str) -> None:
    P = modal_P(A, normalize=normalize)  # type: ignore[arg-type]
    assert np.array_equal(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0.0)
    dec = modal_decomposition(A, normalize=normalize)  # type: ignore[arg-type]
    X = np.random.default_rng(3).normal(size=(200, A.shape[0]))
    Y = np.linalg.solve(dec.U, X.T).T  # x = U y (eq. 19)
    # eq. (22): V = ||y||^2, eq. (24): dV/dt = sum 2 Re(lambda) |y|^2
    np.testing.assert_allclose(V(P, X), np.sum(np.abs(Y) ** 2, axis=1), rtol=1e-9)
    lhs = dVdt(P, X, lambda Z: Z @ A.T)
    rhs = np.sum(2.0 * dec.eigenvalues.real * np.abs(Y) ** 2, axis=1)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-9)
    assert linear_residual(P, A) < 1e-9
    # Hurwitz A: P A + A^T P negative definite
    assert np.max(np.linalg.eigvalsh(P @ A + A.T @ P)) < 0.0


def test_linear_residual_flags_a_non_modal_p() -> None:
    assert linear_residual(w.P_PRINTED, w.A_PRINTED) > 0.1
    assert linear_residual(lyapunov_P(w.A_PRINTED), w.A_PRINTED) > 0.1


def test_modal_p_repeated_eigenvalues_raise() -> None:
    with pytest.raises(DesignError, match='repeated'):
        modal_P(-np.eye(3), normalize='first_row')
    with pytest.raises(DesignError, match='repeated'):
        modal_P(np.array([[-1.0, 1.0], [0.0, -1.0]]), normalize='unit')


def test_modal_p_zero_first_component_uses_largest_component() -> None:
    A = np.array([[-1.0, 0.0, 0.0], [0.0, -2.0, 1.0], [0.0, -1.0, -2.0]])  # e1 + a 2-D block
    with pytest.warns(RuntimeWarning, match='first component is zero'):
        dec = modal_decomposition(A, normalize='first_row')
    assert dec.used_fallback_pivot
    real = int(np.argmin(np.abs(dec.eigenvalues + 1.0)))
    pair = [j for j in range(3) if j != real]
    assert dec.pivot_rows[real] == 0
    for j, p in enumerate(dec.pivot_rows):
        assert dec.U[p, j] == pytest.approx(1.0)
    # the conjugate pair picks the same pivot row, so P stays real
    assert dec.pivot_rows[pair[0]] == dec.pivot_rows[pair[1]] != 0
    with pytest.warns(RuntimeWarning):
        P = modal_P(A, normalize='first_row')
    assert linear_residual(P, A) < 1e-9


def test_modal_p_rejects_bad_input() -> None:
    with pytest.raises(ConfigError):
        modal_P(np.zeros((2, 3)), normalize='unit')
    with pytest.raises(ConfigError):
        modal_P(np.eye(2) * (1 + 1j), normalize='unit')
    with pytest.raises(ConfigError, match='normalize'):
        modal_P(w.A_PRINTED, normalize='bogus')  # type: ignore[arg-type]


def test_lyapunov_p_residual() -> None:
    for A in (w.A_PRINTED, _stable(8, 4)):
        n = A.shape[0]
        P = lyapunov_P(A)
        res = A.T @ P + P @ A + np.eye(n)
        assert np.max(np.abs(res)) <= 1e-10 * max(1.0, np.max(np.abs(A)) * np.max(np.abs(P)))
        assert np.all(np.linalg.eigvalsh(P) > 0.0)
        Q = np.diag(np.arange(1.0, n + 1.0))
        P2 = lyapunov_P(A, Q)
        res2 = A.T @ P2 + P2 @ A + Q
        assert np.max(np.abs(res2)) <= 1e-10 * max(1.0, np.max(np.abs(A)) * np.max(np.abs(P2)))


def test_lyapunov_p_equals_the_previous_scipy_solution() -> None:
    # lyapunov_P solves with python-control's lyap (SciPy method pinned); before, it called
    # scipy.linalg.solve_continuous_lyapunov(A^T, -Q) itself: the same solver, bit for bit
    for A in (w.A_PRINTED, _stable(8, 4)):
        n = A.shape[0]
        for Q in (np.eye(n), np.diag(np.arange(1.0, n + 1.0))):
            P = scipy.linalg.solve_continuous_lyapunov(np.asarray(A).T, -Q)
            np.testing.assert_array_equal(lyapunov_P(A, Q), 0.5 * (P + P.T))


def test_lyapunov_p_rejects_unstable_and_bad_q() -> None:
    with pytest.raises(DesignError, match='Hurwitz'):
        lyapunov_P(np.array([[0.1, 1.0], [0.0, -1.0]]))
    with pytest.raises(ConfigError):
        lyapunov_P(w.A_PRINTED, -np.eye(3))
    with pytest.raises(ConfigError):
        lyapunov_P(w.A_PRINTED, np.eye(2))


def test_v_and_dvdt_vectorised_match_loops() -> None:
    P = w.p_eq26()
    X = np.random.default_rng(5).normal(0.0, 3.0, (50, 3))
    v = V(P, X)
    dv = dVdt(P, X, w.field)
    for i in range(X.shape[0]):
        x = X[i]
        assert v[i] == pytest.approx(x @ P @ x, rel=1e-12)
        f = w.field(x)[0]
        assert dv[i] == pytest.approx(2.0 * x @ P @ f, rel=1e-10, abs=1e-10)
    assert V(P, X[0]).shape == (1,)
    with pytest.raises(ConfigError):
        V(P, np.zeros((3, 2)))
    with pytest.raises(ConfigError, match='field returned shape'):
        dVdt(P, X, lambda Z: Z[:, :2])


def test_lyapunov_function_dataclass() -> None:
    lf = LyapunovFunction(w.P_PRINTED, 'P_printed', 'Wang 1979 eq. (31)')
    assert lf.n == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        lf.name = 'x'  # type: ignore[misc]
    with pytest.raises(ValueError):
        lf.P[0, 0] = 0.0
    L = lf.cholesky
    np.testing.assert_allclose(L @ L.T, w.P_PRINTED, rtol=1e-12)
    X = np.array([[1.0, 2.0, 3.0]])
    assert lf.V(X)[0] == pytest.approx(V(w.P_PRINTED, X)[0])
    assert lf.dVdt(X, w.field)[0] == pytest.approx(dVdt(w.P_PRINTED, X, w.field)[0])
    assert lf.to_dict()['name'] == 'P_printed'
    assert lf.is_lyapunov_for(w.A_PRINTED)
    assert not lf.is_lyapunov_for(np.eye(3))


def test_lyapunov_function_validation() -> None:
    with pytest.raises(ConfigError, match='positive definite'):
        LyapunovFunction(np.diag([1.0, -1.0]), 'bad')
    with pytest.raises(ConfigError, match='symmetric'):
        LyapunovFunction(np.array([[1.0, 0.5], [0.0, 1.0]]), 'bad')
    with pytest.raises(ConfigError, match='name'):
        LyapunovFunction(np.eye(2), '')
