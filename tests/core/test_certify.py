"""Tests of the loop's Lyapunov function and certified region (servo_ros.core.certify)."""

from __future__ import annotations

import numpy as np
import pytest

from servo_ros.core import wang1979
from servo_ros.core.certify import PMethod, loop_lyapunov, loop_region, region_label
from servo_ros.core.loop import LoopModel
from servo_ros.core.params import LoopParams
from servo_ros.core.region import CertifiedLevel, SearchOptions, certified_level

# small but sufficient search: c* of the 3-state loop is stable to 1e-3 relative at this size
FAST = SearchOptions(n_directions=1024, n_grid=128, n_refine=4, n_verify=2000)


@pytest.mark.parametrize('method', list(PMethod))
@pytest.mark.parametrize('which', ['default', 'paper', 'conventional'])
def test_loop_lyapunov_is_a_lyapunov_function_of_the_linear_part(
    which: str, method: PMethod, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    lyap = loop_lyapunov(params, method)
    A = LoopModel(params).linear_matrix()
    P = lyap.P
    assert P.shape == (params.n_states, params.n_states)
    np.testing.assert_allclose(P, P.T, rtol=0.0, atol=1e-12 * np.max(np.abs(P)))
    assert np.min(np.linalg.eigvalsh(P)) > 0.0
    M = A.T @ P + P @ A
    assert np.max(np.linalg.eigvalsh(0.5 * (M + M.T))) < 0.0
    assert lyap.is_lyapunov_for(A)
    assert lyap.name == f'P_{method.value}'
    assert lyap.provenance


def test_lyapunov_equation_method_solves_it(default_loop: LoopParams) -> None:
    lyap = loop_lyapunov(default_loop, PMethod.LYAPUNOV_EQ)
    A = LoopModel(default_loop).linear_matrix()
    P = lyap.P
    # A^T P + P A = -I; residual relative to |A||P| (backward-stable solver)
    res = A.T @ P + P @ A + np.eye(A.shape[0])
    assert np.max(np.abs(res)) <= 1e-10 * np.linalg.norm(A) * np.linalg.norm(P)


def test_eq26_for_the_paper_loop_is_the_modal_p(paper_loop: LoopParams) -> None:
    lyap = loop_lyapunov(paper_loop, PMethod.EQ26)
    A = LoopModel(paper_loop).linear_matrix()
    lam, U = np.linalg.eig(A)
    U = U / U[0]  # first row = 1, as in Wang 1979 eq. (30)
    # eq. (26): P = (U conj(U)^T)^-1
    want = np.linalg.inv(U @ U.conj().T).real
    np.testing.assert_allclose(lyap.P, want, rtol=1e-9)
    # and it is close to P_eq26 of the printed A: they differ only by the rounding of the
    # printed coefficients of eq. (28) (up to 1.1e-3 relative, 32.3636 -> 32.4), which the
    # inverse of U U^H amplifies little here: rel 1e-2
    np.testing.assert_allclose(lyap.P, wang1979.p_eq26(), rtol=1e-2)
    assert lam.size == 3


@pytest.fixture(scope='module')
def paper_region(paper_loop: LoopParams) -> CertifiedLevel:
    return loop_region(paper_loop, loop_lyapunov(paper_loop), options=FAST)


def test_paper_region_matches_the_seed_model(paper_region: CertifiedLevel) -> None:
    ref = certified_level(
        wang1979.lyapunov_eq26(), wang1979.field, options=FAST, region_of=wang1979.region_of
    )
    assert paper_region.status == ref.status == 'found'
    # Our paper-loop field equals eqs. (14)-(16) up to the rounding of the printed
    # coefficients (9.1, 32.4, 4.55: <= 1.1e-3 relative) and P likewise; c* is a smooth
    # function of both, so the two levels agree to a few 1e-3: tolerance 1e-2 (computed:
    # 15.41 for both; the paper takes V = 40 from its two planes)
    assert paper_region.c_star == pytest.approx(ref.c_star, rel=1e-2)
    # the minimiser lies where the integral stage is clamped (bit 1), amplifier linear
    assert paper_region.region is not None
    assert paper_region.region & 2
    assert not paper_region.region & 1
    assert ref.region in (-1, 1)
    assert paper_region.linear_ok


def test_paper_region_is_certified(paper_region: CertifiedLevel, paper_loop: LoopParams) -> None:
    # inside the certified level V decreases along the real switched field
    assert paper_region.verification is not None
    assert paper_region.verification.n_inside_nonneg == 0
    lyap = loop_lyapunov(paper_loop)
    model = LoopModel(paper_loop)
    assert paper_region.x_star is not None
    x = np.array([paper_region.x_star])
    assert lyap.V(x)[0] == pytest.approx(paper_region.c_star, rel=1e-9)
    # at the minimiser dV/dt ~ 0 (the level touches {dV/dt >= 0})
    dv = lyap.dVdt(x, model.field)[0]
    assert abs(dv) <= 1e-6 * float(
        np.linalg.norm(2 * lyap.P @ x[0]) * np.linalg.norm(model.field(x))
    )


def test_default_loop_region_is_found(default_loop: LoopParams) -> None:
    opts = SearchOptions(n_directions=512, n_grid=96, n_refine=2, n_verify=0)
    r = loop_region(default_loop, loop_lyapunov(default_loop), options=opts)
    assert r.status == 'found'
    assert r.linear_ok
    assert r.c_star > 0.0
    assert r.region is not None
    assert r.region & 2  # the integral stage clamps first on the boundary


def test_region_label_bits(paper_loop: LoopParams) -> None:
    label = region_label(paper_loop)
    X = np.array([
        [0.1, 0.0, 0.0],  # linear
        [15.0, 0.0, -25.0],  # amplifier saturated, integral linear (2*10 - 25 = -5)
        [3.1, 0.0, 0.0],  # integral clamped
        [15.0, 0.0, 0.0],  # both
    ])  # fmt: skip
    np.testing.assert_array_equal(label(X), [0, 1, 2, 3])  # type: ignore[operator]


def test_certify_bundles_what_the_monitor_evaluates(default_loop: LoopParams) -> None:
    """The monitor's certificate is the loop's own V, field and c*, computed once."""
    from servo_ros.core.certify import certify

    quick = certify(default_loop, PMethod.EQ26, 64, region=False)
    lyap = loop_lyapunov(default_loop, PMethod.EQ26)
    np.testing.assert_array_equal(quick.lyap.P, lyap.P)
    np.testing.assert_array_equal(quick.abs_p, np.abs(lyap.P))
    assert np.isnan(quick.c_star) and quick.params == default_loop
    x = np.full((3, lyap.n), 1e-4)  # three states, one per row
    np.testing.assert_array_equal(quick.model.field(x), LoopModel(default_loop).field(x))
    full = certify(default_loop, PMethod.EQ26, 64)
    ref = loop_region(default_loop, lyap, options=SearchOptions(n_directions=64)).c_star
    assert full.c_star == ref and full.c_star > 0
