"""Tests of the Wang 1979 model and its printed numbers (servo_ros.core.wang1979)."""

from __future__ import annotations

import numpy as np
import pytest

from servo_ros.core import wang1979 as w
from servo_ros.core.lyapunov import modal_decomposition


def _rng() -> np.random.Generator:
    return np.random.default_rng(1979)


def test_eigenvalues_of_printed_a_match_printed_eq29() -> None:
    lam = np.linalg.eigvals(w.A_PRINTED)
    lam = lam[np.argsort(lam.imag)]
    ref = np.asarray(w.EIGENVALUES_PRINTED)
    ref = ref[np.argsort(ref.imag)]
    # eq. (29) prints real parts to 2 decimals (+-0.005) and 12.4 to 1 decimal (+-0.05)
    np.testing.assert_allclose(lam.real, ref.real, atol=0.005)
    np.testing.assert_allclose(lam.imag, ref.imag, atol=0.05)


def test_eigenvectors_match_printed_u_eq30() -> None:
    dec = modal_decomposition(w.A_PRINTED, normalize='first_row')
    U = dec.U
    Up = np.asarray(w.U_PRINTED)
    # match columns by eigenvalue (printed order: real, then +imag, then -imag)
    order = [int(np.argmin(np.abs(dec.eigenvalues - lam))) for lam in w.EIGENVALUES_PRINTED]
    U = U[:, order]
    np.testing.assert_allclose(U[0], 1.0, atol=1e-12)  # first row = 1, as printed
    # row 2 printed to 3 decimals: real and imaginary part each +-5e-4
    np.testing.assert_allclose(U[1].real, Up[1].real, atol=5e-4)
    np.testing.assert_allclose(U[1].imag, Up[1].imag, atol=5e-4)
    # -1.27 printed to 2 decimals (+-5e-3)
    assert abs(U[2, 0] - Up[2, 0]) <= 5e-3
    # 0.549 -+ j0.317: row 3 of the pair is sensitive to the eq. (29) rounding: from row 2 of
    # (A - lambda I) u = 0, du3/dlambda ~ 0.15, and Im(lambda) = 12.4 is only known to +-0.05,
    # so the printed entry carries up to ~7.5e-3 from the rounded eigenvalue.
    np.testing.assert_allclose(U[2, 1:].real, Up[2, 1:].real, atol=5e-3)
    np.testing.assert_allclose(U[2, 1:].imag, Up[2, 1:].imag, atol=5e-3)


def test_printed_a_is_the_rounded_model_from_parameters() -> None:
    A = w.a_from_parameters()
    # eq. (28) prints -32.75 (2 decimals), 9.1 and 32.4 (1 decimal); the rest is exact
    np.testing.assert_allclose(A, w.A_PRINTED, atol=0.05)
    assert A[1, 1] == pytest.approx(-4.6 * 7.12, abs=1e-12)
    assert abs(A[1, 1] - w.A_PRINTED[1, 1]) <= 0.005


def test_printed_p_is_positive_definite_and_lyapunov_for_printed_a() -> None:
    P = np.asarray(w.P_PRINTED)
    assert np.all(np.linalg.eigvalsh(P) > 0.0)
    m = w.A_PRINTED.T @ P + P @ w.A_PRINTED
    assert np.max(np.linalg.eigvalsh(m)) < 0.0
    assert w.lyapunov_printed().is_lyapunov_for(w.A_PRINTED)


def test_eq32_is_eq31_written_out() -> None:
    chk = w.check_printed_p()
    assert chk.eq32_consistent
    P = w.P_PRINTED
    # eq. (32) cross terms are 2 P_ij, printed to 3-4 significant digits
    assert w.V_COEFFS_PRINTED[3] == pytest.approx(2 * P[0, 1], abs=1e-3)
    assert w.V_COEFFS_PRINTED[5] == pytest.approx(2 * P[1, 2], abs=1e-3)


def test_p_eq26_is_modal_and_first_row_normalised() -> None:
    P = w.p_eq26()
    # P^-1 = U conj(U)^T with a first row of ones: (P^-1)_11 = sum_j |U_1j|^2 = 3 exactly
    assert np.linalg.inv(P)[0, 0] == pytest.approx(3.0, rel=1e-10)
    # eq. (26) from the printed U (eq. 30) is close to ours (U rounded to ~3 decimals)
    chk = w.check_printed_p()
    np.testing.assert_allclose(np.array(chk.p_from_printed_u), P, atol=0.02)


def test_printed_p_is_not_a_modal_p_under_any_scaling() -> None:
    chk = w.check_printed_p()
    P = np.asarray(w.P_PRINTED)
    assert chk.inv_p11_printed == pytest.approx(float(np.linalg.inv(P)[0, 0]), rel=1e-12)
    assert chk.inv_p11_required == pytest.approx(3.0, rel=1e-12)
    # the same diagnostic is ~0 for a genuine modal P, so it discriminates
    dec = modal_decomposition(w.A_PRINTED, normalize='unit')
    g = dec.U.conj().T @ w.p_eq26() @ dec.U
    assert np.max(np.abs(g - np.diag(np.diag(g)))) < 1e-9 * np.max(np.abs(g))
    assert chk.modal_offdiag > 0.1
    assert chk.scaling_fit_residual > 0.1
    assert chk.max_abs_diff > 0.3


def test_switch_on_state_and_its_region() -> None:
    x0 = w.state_from_physical(w.THETA0_PRINTED, 0.0, 0.0)
    # printed as 3.1 (2 significant figures)
    np.testing.assert_allclose(x0, w.X0_PRINTED, atol=0.05)
    assert w.physical_from_state(x0) == pytest.approx((w.THETA0_PRINTED, 0.0, 0.0))
    # Section V: x0 lies above 2x1 + 7.12x2 + x3 = 6, the stage is clamped at once
    assert w.switching_function(w.X0_PRINTED)[0] == pytest.approx(6.2)
    assert w.region_of(w.X0_PRINTED)[0] == w.Region.POS_SAT


def test_field_values_by_hand() -> None:
    # x0 = (3.1, 0, 0): s = 6.2 > 6, eq. (14'), (15'), (16')
    F, reg = w.field_and_region(np.array([[3.1, 0.0, 0.0], [0.5, 0.1, -0.2]]))
    np.testing.assert_allclose(F[0], [0.0, -27.6, 4.55 * 6.0], rtol=1e-14)
    # linear: s = 1 + 0.712 - 0.2 = 1.512
    np.testing.assert_allclose(F[1], [3.56, -4.6 * 1.512, 9.1 * 0.5 + 32.4 * 0.1], rtol=1e-14)
    assert reg.tolist() == [1, 0]


def test_field_linear_region_is_printed_a() -> None:
    X = _rng().uniform(-0.5, 0.5, (2000, 3))  # |s| <= 0.5 * (2 + 7.12 + 1) < 6
    assert np.all(w.region_of(X) == 0)
    # printed A has -32.75 where the field has -4.6 * 7.12 = -32.752
    err = np.abs(w.field(X) - X @ w.A_PRINTED.T)
    assert np.all(err <= 0.0021 * np.abs(X[:, 1:2]) + 1e-12)


def test_field_is_odd_and_continuous_across_the_clamp() -> None:
    rng = _rng()
    X = rng.normal(0.0, 3.0, (5000, 3))
    np.testing.assert_allclose(w.field(-X), -w.field(X), atol=1e-12)
    # points on s = +-6: move x3 so that s = 6 -+ eps
    Y = rng.normal(0.0, 2.0, (2000, 3))
    for sign in (1.0, -1.0):
        Y[:, 2] = sign * 6.0 - 2.0 * Y[:, 0] - 7.12 * Y[:, 1]
        eps = np.array([0.0, 0.0, sign * 1e-9])
        fin, fout = w.field(Y - eps), w.field(Y + eps)
        assert np.all(w.region_of(Y - eps) == 0)
        assert np.all(w.region_of(Y + eps) == int(sign))
        # continuous up to the printed rounding 4.55 * 7.12 = 32.396 vs 32.4
        jump = np.abs(fin - fout)
        assert np.all(jump[:, :2] <= 1e-7)
        assert np.all(jump[:, 2] <= 0.0041 * np.abs(Y[:, 1]) + 1e-7)


def test_field_accepts_one_state_and_rejects_bad_shapes() -> None:
    assert w.field(np.array([3.1, 0.0, 0.0])).shape == (1, 3)
    with pytest.raises(ValueError, match='states X'):
        w.field(np.zeros((4, 2)))


def test_constants_are_read_only() -> None:
    with pytest.raises(ValueError):
        w.P_PRINTED[0, 0] = 1.0
    with pytest.raises(ValueError):
        w.A_PRINTED[0, 0] = 1.0


def test_check_printed_p_to_dict() -> None:
    d = w.check_printed_p().to_dict()
    assert set(d) >= {'inv_p11_printed', 'modal_offdiag', 'is_lyapunov'}
    assert d['is_lyapunov'] is True
