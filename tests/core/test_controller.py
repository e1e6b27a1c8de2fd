"""Tests of the sampled controller chain (servo_ros.core.controller)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from servo_ros.core.controller import Controller, ControllerOutput, integral_coefficients
from servo_ros.core.params import (
    Allocation,
    DerivativeKind,
    DerivativeParams,
    Discretization,
    IntegralForm,
    IntegralParams,
    LoopParams,
)

EPS = float(np.finfo(np.float64).eps)
H = 1e-3


def _pd_loop(form: IntegralForm, **kw: object) -> LoopParams:
    """Ideal PD so that u1 = Kg delta exactly when delta_rate = 0: isolates the integral stage."""
    return LoopParams(
        derivative=DerivativeParams(kind=DerivativeKind.IDEAL_PD),
        integral=IntegralParams(form=form),
        sample_period=H,
        **kw,  # type: ignore[arg-type]
    )


def _run(ctl: Controller, deltas: np.ndarray) -> list[ControllerOutput]:
    return [ctl.step(float(d)) for d in deltas]


def test_integral_coefficients_are_the_exact_per_mode_discretisation() -> None:
    full = integral_coefficients(_pd_loop(IntegralForm.FULL))
    assert full.feedthrough == pytest.approx(2.0, rel=1e-15)
    assert full.clamp == 6.0
    assert full.lin_a == pytest.approx(math.exp(-H / 22.0), rel=1e-15)
    # tau_p u_c' = K (1 - tau_z/tau_p) u1 - u_c, held u1: b = (1 - e^{-h/tau_p}) K (1 - 0.01)
    assert full.lin_b == pytest.approx((1.0 - math.exp(-H / 22.0)) * 200.0 * 0.99, rel=1e-12)
    assert full.sat_a == pytest.approx(math.exp(-H / 0.22), rel=1e-15)  # eq. (6), R2C
    r3 = integral_coefficients(_pd_loop(IntegralForm.R3_NEGLECTED))
    assert r3.lin_a == 1.0
    assert r3.lin_b == pytest.approx(H / 0.11, rel=1e-15)  # eq. (4), R1C = 0.11 s
    conv = integral_coefficients(_pd_loop(IntegralForm.FULL, allocation=Allocation.CONVENTIONAL))
    assert conv.feedthrough == pytest.approx(0.01, rel=1e-15)
    assert conv.lin_b == pytest.approx((1.0 - math.exp(-H / 22.0)) * 0.99, rel=1e-12)


def test_linear_mode_realises_g_under_zoh() -> None:
    # G(s) = 200 (0.22 s + 1)/(22 s + 1) (Wang 1979) driven by a held staircase u1: the ZOH
    # update is exact, so u2 at every sample equals the continuous response of G, built by
    # superposing step responses K [1 - (1 - tau_z/tau_p) e^{-(t - t_i)/tau_p}]
    params = _pd_loop(IntegralForm.FULL)
    kg = params.effective_kg
    levels = [(0, 0.02), (1000, -0.01), (2000, 0.015)]
    n = 3000
    deltas = np.empty(n)
    for (k0, u), (k1, _) in zip(levels, [*levels[1:], (n, 0.0)], strict=True):
        deltas[k0:k1] = u / kg
    out = _run(Controller(params), deltas)
    u1 = np.array([o.u1 for o in out])
    u2 = np.array([o.u2 for o in out])
    assert not any(o.integral_clamped for o in out)
    t = np.arange(n) * H
    exact = np.zeros(n)
    prev = 0.0
    for k0, _ in levels:
        du = u1[k0] - prev
        prev = u1[k0]
        tau = t - t[k0]
        exact += np.where(tau >= 0.0, du * 200.0 * (1.0 - 0.99 * np.exp(-tau / 22.0)), 0.0)
    # rounding: the capacitor recursion has been applied k times (rel 4 k eps of |u2|)
    np.testing.assert_allclose(u2, exact, rtol=0.0, atol=4 * n * EPS * np.max(np.abs(exact)))


def test_r3_neglected_stage_is_a_pure_integrator() -> None:
    # eq. (4)-(5): u_c' = u1/(R1 C), u2 = 2 u1 + u_c, R1 C = 0.11 s
    params = _pd_loop(IntegralForm.R3_NEGLECTED)
    u1 = 0.01
    n = 2000
    out = _run(Controller(params), np.full(n, u1 / params.effective_kg))
    t = np.arange(n) * H
    got_uc = np.array([o.u_c for o in out])
    got_u2 = np.array([o.u2 for o in out])
    v = out[0].u1
    assert v == pytest.approx(u1, rel=1e-15)
    np.testing.assert_allclose(got_uc, v * t / 0.11, rtol=0.0, atol=4 * n * EPS * 0.2)
    np.testing.assert_allclose(got_u2, 2.0 * v + v * t / 0.11, rtol=0.0, atol=4 * n * EPS * 0.3)


@pytest.mark.parametrize('form', list(IntegralForm))
@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_clamped_stage_relaxes_with_r2c(form: IntegralForm, sign: float) -> None:
    # u1 = +-5 V: 2 u1 + u_c stays beyond +-6 V while u_c goes from 0 towards +-6 V, so the
    # stage stays clamped and eq. (6) gives u_c(t) = +-6 (1 - e^{-t/R2C}), R2C = 0.22 s
    params = _pd_loop(form)
    n = 1000
    out = _run(Controller(params), np.full(n, sign * 5.0 / params.effective_kg))
    assert all(o.integral_clamped for o in out)
    assert all(o.u2 == sign * 6.0 for o in out)
    t = np.arange(n) * H
    uc = np.array([o.u_c for o in out])
    np.testing.assert_allclose(uc, sign * 6.0 * (1.0 - np.exp(-t / 0.22)), rtol=0, atol=1e-12)
    # one time constant R2C = 0.22 s = 220 samples: 1 - 1/e of the way
    assert uc[220] == pytest.approx(sign * 6.0 * (1.0 - math.exp(-1.0)), rel=1e-12)


@pytest.mark.parametrize('derivative', list(DerivativeKind))
def test_clamp_is_never_exceeded_and_drive_is_minus_u2(derivative: DerivativeKind) -> None:
    params = LoopParams(derivative=DerivativeParams(kind=derivative))
    ctl = Controller(params)
    rng = np.random.default_rng(3)
    # misalignments up to 0.1 rad: amplifier and clamp both saturate often
    for delta, rate in zip(rng.normal(0, 0.02, 3000), rng.normal(0, 0.5, 3000), strict=True):
        uc_before = ctl.u_c
        o = ctl.step(float(delta), float(rate))
        assert abs(o.u2) <= 6.0
        assert o.drive == -o.u2
        assert o.u_c == uc_before
        assert o.integral_clamped == (abs(2.0 * o.u1 + o.u_c) > 6.0)
        assert abs(o.u_amp) <= 10.0
        assert o.amp_saturated == (abs(params.effective_kg * delta) > 10.0)


def test_ideal_pd_drops_the_rate_term_when_the_amplifier_saturates() -> None:
    params = _pd_loop(IntegralForm.FULL)
    lin = Controller(params).step(0.01, 0.3)
    assert not lin.amp_saturated
    assert lin.u1 == pytest.approx(356.0 * (0.01 + 0.1 * 0.3), rel=1e-15)  # eq. (7)
    sat = Controller(params).step(0.05, 0.3)  # 356 * 0.05 = 17.8 V > 10 V
    assert sat.amp_saturated
    assert sat.u_amp == 10.0
    assert sat.u1 == 10.0


@pytest.mark.parametrize('method', list(Discretization))
def test_lead_chain_initial_and_final_value(method: Discretization) -> None:
    d = DerivativeParams(kind=DerivativeKind.LEAD, lead_a=1.68, lead_t=0.0224, lead_stages=5)
    params = LoopParams(derivative=d, discretization=method, prewarp_frequency=35.0)
    ctl = Controller(params)
    delta = 1e-4
    u_amp = 356.0 * delta
    out = [ctl.step(delta) for _ in range(3000)]
    if method is Discretization.ZOH:
        # ZOH keeps the direct feedthrough D = a of every stage: first output a^n u_amp
        assert out[0].u1 == pytest.approx(1.68**5 * u_amp, rel=1e-12)
    # DC gain 1: after 3 s = 130 T every stage has settled to its input
    assert out[-1].u1 == pytest.approx(u_amp, rel=1e-12)
    np.testing.assert_allclose(out[-1].lead, u_amp, rtol=1e-12)


@pytest.mark.parametrize('method', list(Discretization))
def test_set_state_and_lead_states_round_trip(method: Discretization) -> None:
    params = LoopParams(discretization=method)
    ctl = Controller(params)
    q = (0.1, -0.2, 0.35, 0.0, -1.5)
    ctl.set_state(u_c=0.3, lead=q, u_amp=0.7)
    assert ctl.u_c == 0.3
    # physical states reproduce up to a few roundings of the w <-> q map
    np.testing.assert_allclose(ctl.lead_states(0.7), q, rtol=0.0, atol=1e-14)
    # and the next sample sees exactly that physical state: y_i = a v_i + (1 - a) q_i
    o = ctl.step(0.7 / params.effective_kg)
    np.testing.assert_allclose(o.lead, q, rtol=0.0, atol=1e-14)
    v = o.u_amp
    a = params.derivative.lead_a
    for qi in q:
        v = a * v + (1.0 - a) * qi
    assert o.u1 == pytest.approx(v, rel=1e-13)
    with pytest.raises(ValueError, match='lead state has 2 values'):
        ctl.set_state(u_c=0.0, lead=(0.0, 0.0), u_amp=0.0)


@pytest.mark.parametrize(
    'params',
    [
        LoopParams(),
        LoopParams(discretization=Discretization.ZOH),
        LoopParams(derivative=DerivativeParams(kind=DerivativeKind.IDEAL_PD)),
        LoopParams(computation_delay=True),
    ],
    ids=['tustin', 'zoh', 'pd', 'delay'],
)
def test_reconfigure_with_same_params_is_bumpless(params: LoopParams) -> None:
    rng = np.random.default_rng(5)
    deltas = rng.normal(0.0, 2e-3, 400)
    a, b = Controller(params), Controller(params)
    for dlt in deltas[:200]:
        a.step(float(dlt))
        b.step(float(dlt))
    b.reconfigure(params)
    for dlt in deltas[200:]:
        oa, ob = a.step(float(dlt)), b.step(float(dlt))
        # the state goes w -> q -> w through a few roundings: equal to ~1e-15 of the signal
        assert ob.drive == pytest.approx(oa.drive, rel=1e-12, abs=1e-13)
        assert ob.integral_clamped == oa.integral_clamped


def test_reconfigure_carries_the_physical_states_over() -> None:
    params = LoopParams()
    ctl = Controller(params)
    last = None
    for dlt in np.linspace(0.0, 3e-3, 50):
        last = ctl.step(float(dlt))
    assert last is not None
    before = ctl.lead_states(last.u_amp)
    uc = ctl.u_c
    slower = replace(params, derivative=replace(params.derivative, lead_t=0.03, lead_a=2.0))
    ctl.reconfigure(slower)
    assert ctl.params == slower
    assert ctl.u_c == uc
    np.testing.assert_allclose(ctl.lead_states(last.u_amp), before, rtol=0.0, atol=1e-14)
    # a different number of stages starts them at the steady state of the last input
    fewer = replace(params, derivative=replace(params.derivative, lead_stages=3))
    ctl.reconfigure(fewer)
    np.testing.assert_allclose(ctl.lead_states(last.u_amp), (last.u_amp,) * 3, atol=1e-14)


def test_computation_delay_shifts_the_drive_by_one_sample() -> None:
    rng = np.random.default_rng(9)
    deltas = rng.normal(0.0, 5e-3, 500)
    now = _run(Controller(LoopParams()), deltas)
    late = _run(Controller(LoopParams(computation_delay=True)), deltas)
    assert late[0].drive == 0.0
    for k in range(1, len(deltas)):
        assert late[k].drive == now[k - 1].drive
        assert late[k].u2 == now[k].u2  # the chain itself is not delayed


def test_conventional_allocation_uses_the_effective_gain() -> None:
    params = LoopParams(allocation=Allocation.CONVENTIONAL)
    o = Controller(params).step(1e-5)
    kg = params.amplifier.kg * 200.0
    assert o.u_amp == pytest.approx(kg * 1e-5, rel=1e-15)
    # 0.5 deg is far beyond 10 V / (Kg K) = 0.14 mrad: amplifier saturated from the start
    sat = Controller(params).step(math.radians(0.5))
    assert sat.amp_saturated
    assert sat.u_amp == 10.0
