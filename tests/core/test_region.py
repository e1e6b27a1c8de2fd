"""Tests of the certified-region search (servo_ros.core.region)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable

import numpy as np
import pytest
import scipy.optimize
from numpy.typing import NDArray

from servo_ros.core import wang1979 as w
from servo_ros.core.lyapunov import LyapunovFunction, V, dVdt
from servo_ros.core.region import CertifiedLevel, SearchOptions, certified_level, plane_level
from servo_ros.errors import ConfigError

F64 = NDArray[np.float64]
FAST = SearchOptions(n_directions=2048, n_grid=160, n_verify=4000)


# --- synthetic systems with known answers -----------------------------------------------------


def _sat(v: F64) -> F64:
    return np.clip(v, -1.0, 1.0)


def _g(Z: F64) -> F64:
    """z1' = z1 - 2 sat(z1) (unstable plant, saturated feedback), z2..zn' = (-I + S) z_r.

    With V = |z|^2: dV/dt = 2 z1 (z1 - 2 sat(z1)) - 2 |z_r|^2 (S skew), which is >= 0 only
    for |z1| >= 2 + ...: c* = 4 exactly, attained at z = (+-2, 0, ..., 0), a clamped state.
    """
    n = Z.shape[1]
    out = np.empty_like(Z)
    out[:, 0] = Z[:, 0] - 2.0 * _sat(Z[:, 0])
    if n > 1:
        k = n - 1
        S = np.triu(np.ones((k, k)), 1)
        S = S - S.T
        out[:, 1:] = Z[:, 1:] @ (-np.eye(k) + S).T
    return out


def _mixed(
    n: int, seed: int
) -> tuple[F64, Callable[[F64], F64], Callable[[F64], NDArray[np.int8]]]:
    """x = T z: P = T^-T T^-1, f(x) = T g(T^-1 x); same c* = 4, region = sign of z1 clamp."""
    rng = np.random.default_rng(seed)
    T = np.eye(n) + 0.4 * rng.normal(size=(n, n))
    Ti = np.linalg.inv(T)
    P = Ti.T @ Ti
    P = 0.5 * (P + P.T)

    def f(X: F64) -> F64:
        return _g(X @ Ti.T) @ T.T

    def reg(X: F64) -> NDArray[np.int8]:
        z1 = (X @ Ti.T)[:, 0]
        return np.where(np.abs(z1) > 1.0, np.sign(z1), 0.0).astype(np.int8)

    return P, f, reg


@pytest.mark.parametrize('n', [2, 3, 8])
def test_known_answer_saturated_unstable_mode(n: int) -> None:
    P, f, reg = _mixed(n, seed=n)
    res = certified_level(P, f, options=FAST, region_of=reg)
    assert res.status == 'found'
    assert res.c_star == pytest.approx(4.0, rel=1e-6)
    # every reported level is attained at a point with dV/dt >= 0 (up to the cosine tol.)
    assert res.c_scan >= 4.0 * (1.0 - 1e-9)
    assert abs(res.region or 0) == 1
    assert res.x_star is not None
    x = np.asarray(res.x_star)
    assert V(P, x)[0] == pytest.approx(res.c_star, rel=1e-12)
    assert res.verification is not None
    assert res.verification.passed
    assert res.verification.tight
    assert res.linear_ok


def test_known_answer_plane() -> None:
    # 3-D, P = I, plane z3 = 1: |z1| (|z1| - 2) >= z2^2 + 1 -> z1 = 1 + sqrt(2), z2 = 0,
    # c_plane = z1^2 + 1
    res = plane_level(np.eye(3), _g, axis=2, value=1.0, options=FAST)
    assert res.status == 'found'
    assert res.c_plane == pytest.approx((1.0 + math.sqrt(2.0)) ** 2 + 1.0, rel=1e-6)
    assert res.v_center == pytest.approx(1.0)
    assert res.x_star is not None and res.x_star[2] == pytest.approx(1.0, abs=1e-12)
    assert res.verification is not None and res.verification.passed


def test_unstable_origin_gives_zero() -> None:
    # dV/dt >= 0 arbitrarily close to 0: an unstable linear part
    res = certified_level(np.eye(2), lambda X: 0.1 * X, options=FAST)
    assert res.status == 'origin' and res.c_star == 0.0
    # a centre: dV/dt = 0 exactly along every ray -> no level is certified
    rot = np.array([[0.0, 1.0], [-1.0, 0.0]])
    res = certified_level(np.eye(2), lambda X: X @ rot.T, options=FAST)
    assert res.status == 'origin' and res.c_star == 0.0
    # a constant offset: the origin is not even an equilibrium
    res = certified_level(np.eye(2), lambda X: -X + np.array([0.1, 0.0]), options=FAST)
    assert res.status == 'origin' and res.c_star == 0.0
    # dV/dt = 2 (1e-6 x1^2 - x2^2) >= 0 only in a cone of half-angle 1e-3 rad around the x1
    # axis, which the 2048 ray angles (spacing 3e-3 rad, offset by half) miss: the
    # linearisation check catches it
    A = np.array([[1e-6, 1.0], [-1.0, -1.0]])
    res = certified_level(np.eye(2), lambda X: X @ A.T, options=FAST)
    assert res.status == 'origin' and not res.linear_ok


def test_globally_stable_reports_search_bound() -> None:
    opts = SearchOptions(n_directions=256, n_grid=32, r_max=100.0, n_verify=0)
    res = certified_level(np.eye(3), lambda X: -X, options=opts)
    assert res.status == 'beyond_search'
    assert res.c_star == pytest.approx(1e4)
    assert res.x_star is None


def test_options_validation() -> None:
    with pytest.raises(ConfigError, match='r_max'):
        SearchOptions(r_min=1.0, r_max=0.5)
    with pytest.raises(ConfigError, match='n_directions'):
        SearchOptions(n_directions=1)
    with pytest.raises(ConfigError, match='sampler'):
        SearchOptions(sampler='halton')  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match='axis'):
        plane_level(np.eye(3), _g, axis=3, value=0.0)
    with pytest.raises(ConfigError, match='field returned shape'):
        certified_level(np.eye(2), lambda X: X[:, :1], options=FAST)


# --- the paper's loop ---------------------------------------------------------------------------


def _kkt_reference(P: F64) -> float:
    """Independent c* for the paper: in the u2 = +6 clamp f = B x + c is affine, so
    dV/dt = x^T S x + 2 q^T x with S = PB + B^T P, q = P c.  The minimiser of V on
    {dV/dt >= 0} is interior to the clamp (dV/dt < 0 in the linear region and, by continuity,
    on |s| = 6), hence a KKT point 2 P x = mu (2 S x + 2 q), mu > 0:
    x(mu) = mu (P - mu S)^-1 q.  Scan mu, keep the roots of dV/dt(x(mu)) = 0 inside the clamp.
    The -6 clamp gives the same value (the field is odd, V even)."""
    B = np.array([[0.0, 35.6, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -4.55]])
    c = np.array([0.0, -27.6, 4.55 * 6.0])
    S = P @ B + B.T @ P
    q = P @ c

    def x_of(mu: float) -> F64:
        return mu * np.linalg.solve(P - mu * S, q)

    def h(mu: float) -> float:
        x = x_of(mu)
        return float(x @ S @ x + 2.0 * q @ x)

    mus = np.geomspace(1e-6, 1e4, 100_001)
    X = (
        mus[:, None]
        * np.linalg.solve(P[None] - mus[:, None, None] * S[None], q[None, :, None])[..., 0]
    )
    H = np.einsum('ij,jk,ik->i', X, S, X) + 2.0 * X @ q
    best = math.inf
    for i in np.flatnonzero(np.sign(H[:-1]) != np.sign(H[1:])):
        mu = scipy.optimize.brentq(h, mus[i], mus[i + 1], xtol=1e-15, rtol=1e-15)
        x = x_of(mu)
        if abs(h(mu)) > 1e-8 * (abs(float(x @ S @ x)) + 1.0):
            continue  # a pole of (P - mu S)^-1, not a root
        if w.switching_function(x)[0] <= 6.0:
            continue
        best = min(best, float(x @ P @ x))
    return best


def _grid_plane_min(P: F64, x3: float) -> float:
    """Brute-force in-plane inf of V on {dV/dt >= 0, x != 0}: grid, then local re-gridding."""
    lo, hi, n = np.array([-12.0, -12.0]), np.array([12.0, 12.0]), 801
    best = math.inf
    for _ in range(6):
        g1, g2 = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
        Y = np.stack(np.meshgrid(g1, g2, indexing='ij'), -1).reshape(-1, 2)
        X = np.column_stack([Y, np.full(Y.shape[0], x3)])
        ok = (dVdt(P, X, w.field) >= 0.0) & (np.abs(X).sum(axis=1) > 1e-12)
        v = np.where(ok, V(P, X), np.inf)
        i = int(np.argmin(v))
        best = min(best, float(v[i]))
        span = 20.0 * (hi - lo) / (n - 1)  # +-20 cells: the tangency is flat along the curve
        lo, hi, n = Y[i] - span, Y[i] + span, 401
    return best


@pytest.fixture(scope='module', params=['P_eq26', 'P_printed'])
def paper(request: pytest.FixtureRequest) -> tuple[LyapunovFunction, CertifiedLevel]:
    lf = w.lyapunov_eq26() if request.param == 'P_eq26' else w.lyapunov_printed()
    return lf, certified_level(lf, w.field, region_of=w.region_of)


def test_paper_c_star_matches_kkt_reference(
    paper: tuple[LyapunovFunction, CertifiedLevel],
) -> None:
    lf, res = paper
    assert res.status == 'found'
    assert res.c_star == pytest.approx(_kkt_reference(lf.P), rel=1e-7)


def test_paper_c_star_properties(paper: tuple[LyapunovFunction, CertifiedLevel]) -> None:
    lf, res = paper
    r = res
    assert r.x_star is not None and r.dvdt_star is not None and r.verification is not None
    x = np.asarray(r.x_star)
    # minimiser: on the level, dV/dt ~ 0 (relative to |2 x^T P| |f|), in a clamped region
    f = w.field(x)[0]
    scale = 2.0 * math.sqrt(float(x @ lf.P @ x) * float(f @ lf.P @ f))
    assert abs(r.dvdt_star) <= 1e-6 * scale
    assert r.region in (w.Region.POS_SAT, w.Region.NEG_SAT)
    ver = r.verification
    assert ver.passed and ver.tight
    assert ver.min_v_nonneg >= r.c_star
    assert r.linear_ok
    # switch-on state x0 = (3.1, 0, 0) inside; the 20 deg/s field-practice point outside
    # (Wang 1979 Sec. VI: stable in practice "although outside" the certified region)
    assert lf.V(w.X0_PRINTED)[0] < r.c_star
    assert lf.V(np.array([0.0, w.X2_FIELD_PRACTICE_PRINTED, 0.0]))[0] > r.c_star
    json.dumps(r.to_dict())


def test_paper_planes(paper: tuple[LyapunovFunction, CertifiedLevel]) -> None:
    lf, res = paper
    for x3 in (6.0, 0.0):
        pl = plane_level(lf, w.field, axis=2, value=x3, region_of=w.region_of)
        assert pl.status == 'found'
        # a plane is a subset of the space: its level cannot be below c*
        assert pl.c_plane >= res.c_star * (1.0 - 1e-9)
        # independent brute-force grid: from above, converging
        ref = _grid_plane_min(lf.P, x3)
        assert ref >= pl.c_plane * (1.0 - 1e-9)
        assert ref == pytest.approx(pl.c_plane, rel=1e-4)
        assert pl.verification is not None and pl.verification.passed
    # the +-6 planes are mirror images (odd field, even V)
    a = plane_level(lf, w.field, axis=2, value=6.0, options=FAST)
    b = plane_level(lf, w.field, axis=2, value=-6.0, options=FAST)
    assert a.c_plane == pytest.approx(b.c_plane, rel=1e-6)


def test_paper_plane_restricted_to_positive_clamp_is_not_lower() -> None:
    # Fig. 3(a) draws the u2 = +6 clamp only; restricting the violating set cannot lower it
    lf = w.lyapunov_printed()
    full = plane_level(lf, w.field, axis=2, value=6.0, options=FAST)
    pos = plane_level(
        lf,
        w.field,
        axis=2,
        value=6.0,
        options=FAST,
        restrict=lambda X: w.region_of(X) == w.Region.POS_SAT,
        region_of=w.region_of,
    )
    assert pos.c_plane >= full.c_plane * (1.0 - 1e-9)
    assert pos.region == w.Region.POS_SAT


def test_paper_fig3_readings_printed() -> None:
    # Fig. 3 readings (V = 80 on x3 = +6, V = 40 on x3 = 0) come off level curves drawn at
    # 40, 50, 80: they are no finer than the spacing of the drawn levels (~25 %).
    lf = w.lyapunov_printed()
    for x3, reading in w.PLANE_READINGS_PRINTED:
        pl = plane_level(lf, w.field, axis=2, value=x3, options=FAST)
        assert pl.c_plane == pytest.approx(reading, rel=0.25)


def test_paper_region_v40_contains_violating_points() -> None:
    # the paper takes V = 40 (printed P) as the region; the exact c* is lower, so inside
    # {V < 40} there are states with dV/dt > 0 (just beyond the tangency point x*)
    lf = w.lyapunov_printed()
    res = certified_level(lf, w.field, options=FAST)
    x = 1.02 * np.asarray(res.x_star)
    assert lf.V(x)[0] < w.V_REGION_PRINTED
    assert lf.dVdt(x, w.field)[0] > 0.0
