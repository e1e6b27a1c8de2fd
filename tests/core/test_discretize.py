"""Tests of the lead-stage discretisation (servo_ros.core.discretize)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from servo_ros.core.discretize import StageCoefficients, lead_stage, prewarped_step
from servo_ros.core.params import Discretization
from servo_ros.errors import ConfigError

# (a, T [s], h [s]): the default designed stage, a slow and a coarse-sampled one
CASES = [(1.6782004539342277, 0.02205515115367851, 1e-3), (5.0, 0.1, 1e-3), (2.0, 0.01, 5e-3)]


def _response(st: StageCoefficients, z: complex) -> complex:
    return st.cd * st.bd / (z - st.ad) + st.dd


def _continuous(a: float, t: float, s: complex) -> complex:
    return (1.0 + a * t * s) / (1.0 + t * s)


def _run(st: StageCoefficients, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outputs y_k and discrete states w_k of the stage for the input sequence v."""
    w = 0.0
    ys, ws = np.empty(v.size), np.empty(v.size)
    for k, vk in enumerate(v):
        ws[k] = w
        ys[k] = st.cd * w + st.dd * vk
        w = st.ad * w + st.bd * vk
    return ys, ws


@pytest.mark.parametrize(('a', 't', 'h'), CASES)
def test_zoh_stage_is_step_invariant(a: float, t: float, h: float) -> None:
    st = lead_stage(a, t, h, method=Discretization.ZOH, prewarp=1.0)
    n = 400
    y, _ = _run(st, np.ones(n))
    k = np.arange(n)
    # continuous step response of (1 + a T s)/(1 + T s): 1 + (a - 1) exp(-t/T)
    exact = 1.0 + (a - 1.0) * np.exp(-k * h / t)
    # ZOH is exact for a held input; only rounding (a few ulp of O(a) values) remains
    np.testing.assert_allclose(y, exact, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize(('a', 't', 'h'), CASES)
def test_tustin_stage_matches_continuous_response_at_prewarp_frequency(
    a: float, t: float, h: float
) -> None:
    for wp in (0.2 / t, 1.0 / (t * math.sqrt(a)), 0.9 * math.pi / h):
        st = lead_stage(a, t, h, method=Discretization.TUSTIN, prewarp=wp)
        got = _response(st, complex(np.exp(1j * wp * h)))
        want = _continuous(a, t, 1j * wp)
        assert abs(got - want) <= 1e-12 * abs(want)


@pytest.mark.parametrize(('a', 't', 'h'), CASES)
def test_tustin_stage_is_the_bilinear_map_everywhere(a: float, t: float, h: float) -> None:
    wp = 1.0 / (t * math.sqrt(a))
    st = lead_stage(a, t, h, method=Discretization.TUSTIN, prewarp=wp)
    hp = prewarped_step(h, wp)
    w = np.geomspace(1e-2, 0.99 * math.pi / h, 50)
    z = np.exp(1j * w * h)
    got = np.array([_response(st, complex(zi)) for zi in z])
    # H(z) = Hc(s) with s = (2/hp)(z - 1)/(z + 1) = j (2/hp) tan(w h/2)
    want = _continuous(a, t, 2.0 / hp * (z - 1.0) / (z + 1.0))
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=0.0)


@pytest.mark.parametrize('method', list(Discretization))
@pytest.mark.parametrize(('a', 't', 'h'), CASES)
def test_dc_gain_is_one(method: Discretization, a: float, t: float, h: float) -> None:
    st = lead_stage(a, t, h, method=method, prewarp=1.0 / (t * math.sqrt(a)))
    # (1 + a T s)/(1 + T s) at s = 0 is 1; z = 1 for both maps.  Relative rounding of
    # bd/(1 - ad) with 1 - ad ~ h/T: about eps T/h, bounded by 1e-12 here
    assert st.dc_gain() == pytest.approx(1.0, abs=1e-12)
    assert _response(st, 1.0) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize(('a', 't', 'h'), CASES)
def test_zoh_physical_state_is_the_discrete_state_and_the_exact_capacitor(
    a: float, t: float, h: float
) -> None:
    st = lead_stage(a, t, h, method=Discretization.ZOH, prewarp=1.0)
    rng = np.random.default_rng(7)
    v = rng.normal(0.0, 1.0, 300)
    y, w = _run(st, v)
    q = (y - a * v) / (1.0 - a)
    np.testing.assert_allclose(q, w, rtol=0.0, atol=1e-12)
    # T q' = v - q with v held: q_{k+1} = e^{-h/T} q_k + (1 - e^{-h/T}) v_k exactly
    e = math.exp(-h / t)
    np.testing.assert_allclose(q[1:], e * q[:-1] + (1.0 - e) * v[:-1], rtol=0.0, atol=1e-12)


@pytest.mark.parametrize(('a', 't', 'h'), CASES)
def test_tustin_physical_state_obeys_the_trapezoidal_rule(a: float, t: float, h: float) -> None:
    wp = 1.0 / (t * math.sqrt(a))
    st = lead_stage(a, t, h, method=Discretization.TUSTIN, prewarp=wp)
    hp = prewarped_step(h, wp)
    rng = np.random.default_rng(11)
    v = rng.normal(0.0, 1.0, 300)
    y, _ = _run(st, v)
    q = (y - a * v) / (1.0 - a)
    # output y = a v + (1 - a) q of the physical stage (definition of q), and q follows
    # T q' = v - q integrated by the trapezoidal rule with the prewarped step hp
    f = (v - q) / t
    np.testing.assert_allclose(q[1:] - q[:-1], 0.5 * hp * (f[1:] + f[:-1]), rtol=0, atol=1e-12)


def test_tustin_physical_state_converges_to_continuous_capacitor() -> None:
    a, t = 1.6782004539342277, 0.02205515115367851
    h = 1e-3
    st = lead_stage(a, t, h, method=Discretization.TUSTIN, prewarp=35.0)
    w0 = 20.0
    n = 2000
    tk = np.arange(n) * h
    y, _ = _run(st, np.sin(w0 * tk))
    q = (y - a * np.sin(w0 * tk)) / (1.0 - a)
    # continuous: q = Im(e^{j w0 t}/(1 + j w0 T)) + transient (w0 T/(1 + (w0 T)^2)) e^{-t/T}
    g = 1.0 / (1.0 + 1j * w0 * t)
    exact = np.imag(g * np.exp(1j * w0 * tk)) + (w0 * t / (1.0 + (w0 * t) ** 2)) * np.exp(-tk / t)
    # trapezoidal rule: global error O((h/T)^2) relative; (h/T)^2 = 2e-3
    assert np.max(np.abs(q - exact)) <= (h / t) ** 2


def test_prewarped_step_values_and_limits() -> None:
    h = 1e-3
    # 2 tan(w h/2)/w -> h for w -> 0, always > h, and is the exact Tustin step at w
    assert prewarped_step(h, 1e-3) == pytest.approx(h, rel=1e-12)
    for w in (10.0, 35.0, 1000.0, 3000.0):
        hp = prewarped_step(h, w)
        assert hp > h
        assert hp == pytest.approx(2.0 * math.tan(0.5 * w * h) / w, rel=1e-15)


@pytest.mark.parametrize(('h', 'w', 'name'), [
    (1e-3, 0.0, 'prewarp_frequency'),
    (1e-3, -1.0, 'prewarp_frequency'),
    (1e-3, math.pi / 1e-3, 'prewarp_frequency'),
    (1e-3, 5000.0, 'prewarp_frequency'),
    (0.0, 10.0, 'sample_period'),
    (math.nan, 10.0, 'sample_period'),
])  # fmt: skip
def test_prewarped_step_rejects_bad_arguments(h: float, w: float, name: str) -> None:
    with pytest.raises(ConfigError, match=f"'{name}'"):
        prewarped_step(h, w)


def test_tustin_and_zoh_agree_to_first_order() -> None:
    # both are consistent discretisations: at w h << 1 they differ by O(w h)
    a, t, h = 2.0, 0.02, 1e-4
    zoh = lead_stage(a, t, h, method=Discretization.ZOH, prewarp=30.0)
    tus = lead_stage(a, t, h, method=Discretization.TUSTIN, prewarp=30.0)
    for w in (5.0, 30.0, 100.0):
        z = complex(np.exp(1j * w * h))
        assert abs(_response(zoh, z) - _response(tus, z)) <= (a - 1.0) * w * h


def _random_stages(n: int) -> list[tuple[float, float, float, float]]:
    """(a, T, h, prewarp) over the ranges a loop may use: a in (1, 20], T 1 ms..1 s."""
    rng = np.random.default_rng(1)
    out = []
    for _ in range(n):
        a, t = float(rng.uniform(1.01, 20.0)), float(10 ** rng.uniform(-3.0, 0.0))
        h = float(10 ** rng.uniform(-4.0, -2.0))
        out.append((a, t, h, float(rng.uniform(0.01, 0.99)) * math.pi / h))
    return out


@pytest.mark.parametrize('method', list(Discretization))
def test_stage_coefficients_agree_with_python_control_c2d(method: Discretization) -> None:
    # the per-sample coefficients stay hand-written (bit-exact path); python-control's c2d of
    # the stage realisation (A, B, C, D) = (-1/T, 1/T, 1 - a, a) gives the same ones to
    # rounding: Tustin within 2 ulp of the largest coefficient (a: |cd|, |dd| <= a) -- the
    # same few operations in another order; ZOH within 32 ulp -- c2d goes through the matrix
    # exponential (Pade with scaling and squaring) where we take exp(-h/T) of a scalar
    ulps = 2.0 if method is Discretization.TUSTIN else 32.0
    for a, t, h, wp in [(a, t, h, 1.0 / (t * math.sqrt(a))) for a, t, h in CASES] + (
        _random_stages(300)
    ):
        st = lead_stage(a, t, h, method=method, prewarp=wp)
        sys = control.ss([[-1.0 / t]], [[1.0 / t]], [[1.0 - a]], [[a]])
        if method is Discretization.TUSTIN:
            d = control.c2d(sys, h, 'tustin', prewarp_frequency=wp)
        else:
            d = control.c2d(sys, h, 'zoh')
        got = np.array([d.A[0, 0], d.B[0, 0], d.C[0, 0], d.D[0, 0]])
        want = np.array([st.ad, st.bd, st.cd, st.dd])
        np.testing.assert_allclose(got, want, rtol=0.0, atol=ulps * np.finfo(float).eps * a)
