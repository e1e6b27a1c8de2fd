"""Tests of the closed-loop models (servo_ros.core.loop)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from numpy.typing import NDArray

from servo_ros.core import wang1979
from servo_ros.core.controller import Controller
from servo_ros.core.loop import LoopModel, analysis_state, discrete_closed_loop_matrix
from servo_ros.core.params import LoopParams, PlantParams
from servo_ros.core.plant import Plant, PlantState

F64 = NDArray[np.float64]

# Wang 1979 eq. (14)-(16) with unrounded coefficients: 356/10, 10 Km/J R2/R1 = 9.2,
# 10 Km/J R2/R1 Kg Td/10 = 4.6 * 7.12 = 32.752, 10 Km/J = 4.6, 1/R1C = 9.0909..,
# Kg Td/(10 R1C) = 3.56/0.11 = 32.3636..
A_EXACT = np.array(
    [[0.0, 35.6, 0.0], [-9.2, -32.752, -4.6], [1.0 / 0.11, 3.56 / 0.11, 0.0]], dtype=np.float64
)
# half a unit of the last printed digit of every entry of eq. (28)
A_PRINT_TOL = np.array([[0.0, 0.05, 0.0], [0.05, 0.005, 0.05], [0.05, 0.05, 0.0]])


def test_paper_linear_matrix_is_the_exact_eq28(paper_loop: LoopParams) -> None:
    A = LoopModel(paper_loop).linear_matrix()
    np.testing.assert_allclose(A, A_EXACT, rtol=1e-12, atol=1e-12)
    # and the seed-000 module builds the same matrix from the physical parameters
    np.testing.assert_allclose(A, wang1979.a_from_parameters(), rtol=1e-12, atol=1e-12)


def test_paper_linear_matrix_matches_printed_eq28_to_its_rounding(paper_loop: LoopParams) -> None:
    A = LoopModel(paper_loop).linear_matrix()
    # printed -32.75 (2 decimals), the others to 1 decimal; 32.3636 -> 32.4 is the largest
    # rounding (0.036), so a flat 0.01 would not hold for the printed numbers
    assert np.all(np.abs(A - np.asarray(wang1979.A_PRINTED)) <= A_PRINT_TOL)


def test_paper_eigenvalues_match_printed_eq29(paper_loop: LoopParams) -> None:
    lam = np.linalg.eigvals(LoopModel(paper_loop).linear_matrix())
    real = lam[np.abs(lam.imag) < 1e-9]
    pair = lam[lam.imag > 1e-9]
    assert real.size == 1
    assert pair.size == 1
    # printed -4.17, -14.29 (2 decimals: +-0.005) and 12.4 (1 decimal: +-0.05)
    assert abs(real[0].real - (-4.17)) <= 0.005
    assert abs(pair[0].real - (-14.29)) <= 0.005
    assert abs(pair[0].imag - 12.4) <= 0.05


def _random_states(model: LoopModel, m: int, scale: float, seed: int) -> F64:
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, scale, (m, model.n))


@pytest.mark.parametrize(
    ('which', 'scale'), [('paper', 2.0), ('default', 0.5), ('conventional', 8.0)]
)
def test_field_is_linear_inside_the_linear_region(
    which: str, scale: float, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    model = LoopModel(params)
    A = model.linear_matrix()
    X = _random_states(model, 4000, scale, 1)
    sat = model.saturation_state(X)
    lin = ~(sat['amplifier'] | sat['integral'] | sat['power'])
    assert 100 < np.count_nonzero(lin) < X.shape[0]  # both kinds of state are sampled
    F = model.field(X[lin])
    # identical arithmetic up to the order of the sums: rel 1e-12 of the row scale
    row_scale = np.abs(X[lin]) @ np.abs(A).T + 1e-300
    assert np.all(np.abs(F - X[lin] @ A.T) <= 1e-12 * row_scale)
    np.testing.assert_array_equal(F, model.field(X[lin], linear=True))
    # outside, the real field differs from the linear one
    assert not np.allclose(model.field(X[~lin]), X[~lin] @ A.T)


def test_paper_field_equals_printed_eqs_14_16_up_to_coefficient_rounding(
    paper_loop: LoopParams,
) -> None:
    model = LoopModel(paper_loop)
    rng = np.random.default_rng(1979)
    X = rng.uniform(-1.0, 1.0, (20000, 3)) * np.array([10.0, 4.0, 12.0])  # |x1| <= 10: amp linear
    ours = model.field(X)
    printed, region = wang1979.field_and_region(X)
    lin = region == 0
    assert 1000 < np.count_nonzero(lin) < X.shape[0] - 1000
    # same switching function s = 2 x1 + 7.12 x2 + x3 (7.12 = 2 Kg Td/10 is exact)
    sat = model.saturation_state(X)
    np.testing.assert_array_equal(sat['integral'], ~lin)
    # dx1 = 35.6 x2, dx2 = -4.6 s or -27.6 sign(s): exact (one rounding)
    np.testing.assert_allclose(ours[:, 0], printed[:, 0], rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(ours[:, 1], printed[:, 1], rtol=1e-13, atol=1e-12)
    # dx3: printed 9.1, 32.4 (1 decimal) and 4.55 (2 decimals) are roundings of 1/0.11,
    # 3.56/0.11 and 1/0.22: |error| <= 0.05 |x1| + 0.05 |x2| resp. 0.005 |6 sign(s) - x3|
    err = np.abs(ours[:, 2] - printed[:, 2])
    sg = np.sign(wang1979.switching_function(X))
    bound = np.where(lin, 0.05 * np.abs(X[:, 0]) + 0.05 * np.abs(X[:, 1]),
                     0.005 * np.abs(6.0 * sg - X[:, 2]))  # fmt: skip
    assert np.all(err <= bound + 1e-12)
    # in aggregate the two fields agree to the printed precision (rel 1e-2)
    assert np.linalg.norm(ours - printed) <= 1e-2 * np.linalg.norm(printed)


def test_paper_field_in_the_clamped_region_is_eq15_16(paper_loop: LoopParams) -> None:
    model = LoopModel(paper_loop)
    X = np.array([[3.1, 0.0, 0.0], [-3.1, 0.0, 0.0], [1.0, 2.0, -1.0], [0.5, -3.0, 4.0]])
    s = 2.0 * X[:, 0] + 7.12 * X[:, 1] + X[:, 2]
    assert np.all(np.abs(s) > 6.0)
    F = model.field(X)
    sg = np.sign(s)
    np.testing.assert_allclose(F[:, 0], 35.6 * X[:, 1], rtol=1e-15)
    np.testing.assert_allclose(F[:, 1], -27.6 * sg, rtol=1e-15)  # 10 Km/J 6 V
    np.testing.assert_allclose(F[:, 2], (6.0 * sg - X[:, 2]) / 0.22, rtol=1e-14)  # eq. (6)


def test_amplifier_saturation_drops_the_rate_term(paper_loop: LoopParams) -> None:
    model = LoopModel(paper_loop)
    # x1 = 15 V > 10 V: u1 = 10 V (no derivative), u2 = 2*10 + x3 clamps unless x3 < -14
    X = np.array([[15.0, 1.0, -15.0], [-12.0, -2.0, 17.0]])
    sat = model.saturation_state(X)
    assert sat['amplifier'].all()
    assert not sat['integral'].any()
    F = model.field(X)
    u2 = 2.0 * np.sign(X[:, 0]) * 10.0 + X[:, 2]
    np.testing.assert_allclose(F[:, 1], -4.6 * u2, rtol=1e-14)
    np.testing.assert_allclose(F[:, 2], np.sign(X[:, 0]) * 10.0 / 0.11, rtol=1e-14)


def test_power_stage_limit_below_the_clamp(paper_loop: LoopParams) -> None:
    weak = replace(paper_loop, plant=PlantParams(km_over_j=0.46, drive_limit=3.0))
    model = LoopModel(weak)
    X = np.array([[2.0, 0.0, 0.0], [0.2, 0.0, 0.0]])  # u2 = 4 V (> 3 V) and 0.4 V
    sat = model.saturation_state(X)
    np.testing.assert_array_equal(sat['power'], [True, False])
    F = model.field(X)
    np.testing.assert_allclose(F[:, 1], [-4.6 * 3.0, -4.6 * 0.4], rtol=1e-14)


def test_state_names_and_analysis_state(default_loop: LoopParams) -> None:
    model = LoopModel(default_loop)
    names = model.state_names
    assert len(names) == model.n == 8
    assert names[:3] == ('x1_kg_delta', 'x2_10_omega', 'x3_u_c')
    x = analysis_state(
        default_loop, delta=1e-3, omega=0.2, u_c=1.5, lead=(1.0, 2.0, 3.0, 4.0, 5.0)
    )
    np.testing.assert_allclose(x, [default_loop.effective_kg * 1e-3, 2.0, 1.5, 1, 2, 3, 4, 5])


def _one_step_matrix(params: LoopParams, eps: float) -> F64:
    """One sample of the real Controller and Plant from eps-sized basis states (test-local).

    State order as in discrete_closed_loop_matrix: theta, omega, u_c, w_1..w_n, pending.
    With eps = 1e-9 V (or rad) nothing can saturate, so the map is the linear one.
    """
    nl = params.derivative.n_states
    nd = 1 if params.computation_delay else 0
    n = 3 + nl + nd
    phi = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        ctl = Controller(params)
        ctl._u_c = float(e[2])
        ctl._w = [float(v) for v in e[3 : 3 + nl]]
        if nd:
            ctl._pending = float(e[-1])
        plant = Plant(params.plant, params.sample_period, PlantState(float(e[0]), float(e[1])))
        out = ctl.step(plant.theta, plant.omega)
        plant.step(out.drive)
        col = [plant.theta, plant.omega, ctl.u_c, *ctl._w]
        if nd:
            col.append(ctl._pending)
        phi[:, j] = np.array(col) / eps
    return phi


@pytest.mark.parametrize(
    'case',
    [
        'paper',
        'paper_delay',
        'default',
        'default_delay',
    ],
)
def test_discrete_matrix_is_one_linear_sample_of_the_real_code(
    case: str, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(case.split('_')[0] + '_loop')
    if case.endswith('delay'):
        params = replace(params, computation_delay=True)
    phi = discrete_closed_loop_matrix(params)
    ref = _one_step_matrix(params, 1e-9)
    # ref is exact up to rounding of eps-sized numbers divided by eps: rel ~1e-9 of a column
    np.testing.assert_allclose(phi, ref, rtol=1e-6, atol=1e-6 * np.max(np.abs(ref)))


@pytest.mark.parametrize(
    'case',
    [
        'paper',
        'paper_delay',
        'default',
        'default_delay',
    ],
)
def test_discrete_poles_are_exp_of_continuous_poles(
    case: str, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(case.split('_')[0] + '_loop')
    if case.endswith('delay'):
        params = replace(params, computation_delay=True)
    h = params.sample_period
    s = np.linalg.eigvals(LoopModel(params).linear_matrix())
    z = np.linalg.eigvals(discrete_closed_loop_matrix(params))
    # The sampled loop differs from the continuous one by the ZOH (half a sample of lag),
    # the Tustin warping and the optional one-sample delay: each continuous pole s moves by
    # ds = O(|s|^2 h), i.e. |z - e^{s h}| = |e^{s h}| |e^{ds h} - 1| = O((|s| h)^2).
    # Bound used: |z - e^{s h}| <= 2 (|s| h)^2 (constant 2: the delay doubles the ZOH lag).
    # A delay adds one extra discrete pole (near 0) that has no continuous counterpart.
    remaining = list(z)
    for si in s:
        target = np.exp(si * h)
        j = int(np.argmin([abs(zi - target) for zi in remaining]))
        assert abs(remaining[j] - target) <= 2.0 * (abs(si) * h) ** 2, (si, remaining[j])
        remaining.pop(j)
    assert len(remaining) == (1 if params.computation_delay else 0)
    assert all(abs(zi) < 0.1 for zi in remaining)


def test_discrete_matrix_dimension(default_loop: LoopParams) -> None:
    assert discrete_closed_loop_matrix(default_loop).shape == (8, 8)
    delayed = replace(default_loop, computation_delay=True)
    assert discrete_closed_loop_matrix(delayed).shape == (9, 9)
