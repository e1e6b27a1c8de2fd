"""Tests of the loop parameters (servo_ros.core.params)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import pytest

from servo_ros.core.params import (
    Allocation,
    AmplifierParams,
    DerivativeKind,
    DerivativeParams,
    Discretization,
    IntegralForm,
    IntegralParams,
    LoopParams,
    PlantParams,
)
from servo_ros.errors import ConfigError

ARCSEC_PER_RAD = 180.0 * 3600.0 / math.pi

# (constructor, parameter name in the message, bad value, text of the allowed range)
INVALID: list[tuple[Callable[[], object], str, str, str]] = [
    (lambda: PlantParams(km_over_j=0.0), 'km_over_j', '0.0', '> 0'),
    (lambda: PlantParams(km_over_j=-0.46), 'km_over_j', '-0.46', '> 0'),
    (lambda: PlantParams(drive_limit=0.0), 'drive_limit', '0.0', '> 0'),
    (lambda: AmplifierParams(kg=-356.0), 'kg', '-356.0', '> 0'),
    (lambda: AmplifierParams(limit=0.0), 'amplifier_limit', '0.0', '> 0'),
    (lambda: DerivativeParams(td=0.0), 'td', '0.0', '> 0'),
    (lambda: DerivativeParams(lead_a=1.0), 'lead_a', '1.0', '(1, 1e+06]'),
    (lambda: DerivativeParams(lead_a=0.5), 'lead_a', '0.5', '(1, 1e+06]'),
    (lambda: DerivativeParams(lead_a=2e6), 'lead_a', '2000000.0', '(1, 1e+06]'),
    (lambda: DerivativeParams(lead_t=-0.01), 'lead_t', '-0.01', '> 0'),
    (lambda: DerivativeParams(lead_stages=0), 'lead_stages', '0', '[1, 12]'),
    (lambda: DerivativeParams(lead_stages=13), 'lead_stages', '13', '[1, 12]'),
    (lambda: DerivativeParams(lead_stages=5.0), 'lead_stages', '5.0', '[1, 12]'),  # type: ignore[arg-type]
    (lambda: DerivativeParams(lead_stages=True), 'lead_stages', 'True', '[1, 12]'),
    (lambda: DerivativeParams(kind='lead'), 'derivative', "'lead'", "'ideal_pd', 'lead'"),  # type: ignore[arg-type]
    (lambda: IntegralParams(gain=0.0), 'integral_gain', '0.0', '> 0'),
    (lambda: IntegralParams(tau_zero=-0.22), 'tau_zero', '-0.22', '> 0'),
    (lambda: IntegralParams(tau_pole=0.0), 'tau_pole', '0.0', '> 0'),
    (lambda: IntegralParams(tau_pole=0.22), 'tau_pole', '0.22', 'tau_zero = 0.22'),
    (lambda: IntegralParams(tau_pole=0.1), 'tau_pole', '0.1', 'tau_zero = 0.22'),
    (lambda: IntegralParams(clamp=0.0), 'integral_clamp', '0.0', '> 0'),
    (lambda: IntegralParams(form='full'), 'integral_form', "'full'", "'r3_neglected', 'full'"),  # type: ignore[arg-type]
    (lambda: LoopParams(sample_period=0.0), 'sample_period', '0.0', '[1e-06, 1]'),
    (lambda: LoopParams(sample_period=2.0), 'sample_period', '2.0', '[1e-06, 1]'),
    (lambda: LoopParams(prewarp_frequency=0.0), 'prewarp_frequency', '0.0', '> 0'),
    # Tustin prewarping needs omega h < pi: pi/1e-3 = 3141.59 rad/s
    (lambda: LoopParams(prewarp_frequency=4000.0), 'prewarp_frequency', '4000.0', '3141.59'),
    (
        lambda: LoopParams(allocation='conventional'),  # type: ignore[arg-type]
        'allocation',
        "'conventional'",
        "'integral_first', 'conventional'",
    ),
    (lambda: LoopParams(discretization='zoh'), 'discretization', "'zoh'", "'tustin', 'zoh'"),  # type: ignore[arg-type]
    (lambda: LoopParams(computation_delay=1), 'computation_delay', '1', 'bool'),  # type: ignore[arg-type]
]


@pytest.mark.parametrize(('make', 'name', 'value', 'allowed'), INVALID)
def test_every_validation_names_parameter_value_and_range(
    make: Callable[[], object], name: str, value: str, allowed: str
) -> None:
    with pytest.raises(ConfigError) as info:
        make()
    msg = str(info.value)
    assert f"'{name}'" in msg
    assert f'= {value}' in msg
    assert allowed in msg
    assert '\n' not in msg
    assert isinstance(info.value, ValueError)  # ConfigError is also a ValueError


FLOAT_FIELDS: list[tuple[Callable[[float], object], str]] = [
    (lambda v: PlantParams(km_over_j=v), 'km_over_j'),
    (lambda v: PlantParams(drive_limit=v), 'drive_limit'),
    (lambda v: AmplifierParams(kg=v), 'kg'),
    (lambda v: AmplifierParams(limit=v), 'amplifier_limit'),
    (lambda v: DerivativeParams(td=v), 'td'),
    (lambda v: DerivativeParams(lead_a=v), 'lead_a'),
    (lambda v: DerivativeParams(lead_t=v), 'lead_t'),
    (lambda v: IntegralParams(gain=v), 'integral_gain'),
    (lambda v: IntegralParams(tau_zero=v), 'tau_zero'),
    (lambda v: IntegralParams(tau_pole=v), 'tau_pole'),
    (lambda v: IntegralParams(clamp=v), 'integral_clamp'),
    (lambda v: LoopParams(sample_period=v), 'sample_period'),
    (lambda v: LoopParams(prewarp_frequency=v), 'prewarp_frequency'),
]


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(('make', 'name'), FLOAT_FIELDS)
def test_nan_and_inf_are_rejected(make: Callable[[float], object], name: str, bad: float) -> None:
    with pytest.raises(ConfigError) as info:
        make(bad)
    msg = str(info.value)
    assert f"'{name}'" in msg
    assert repr(bad) in msg
    assert 'finite' in msg


@pytest.mark.parametrize(('make', 'name'), FLOAT_FIELDS)
def test_non_numbers_are_rejected(make: Callable[[object], object], name: str) -> None:
    with pytest.raises(ConfigError, match=f"'{name}'"):
        make('fast')


@pytest.mark.parametrize(
    'value',
    [PlantParams(), AmplifierParams(), DerivativeParams(), IntegralParams(), LoopParams()],
    ids=lambda v: type(v).__name__,
)
def test_parameters_are_frozen(value: object) -> None:
    first = dataclasses.fields(value)[0].name  # type: ignore[arg-type]
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(value, first, getattr(value, first))


def test_defaults_are_the_printed_1979_values() -> None:
    # Wang 1979 eq. (3), (6), (7), (8) and the printed G(s) = 200 (0.22 s + 1)/(22 s + 1)
    assert PlantParams().km_over_j == 0.46
    assert AmplifierParams().kg == 356.0
    assert AmplifierParams().limit == 10.0
    assert DerivativeParams().td == 0.1
    ip = IntegralParams()
    assert (ip.gain, ip.tau_zero, ip.tau_pole, ip.clamp) == (200.0, 0.22, 22.0, 6.0)


def test_integral_derived_values_printed_in_seed000_eq4_eq5() -> None:
    ip = IntegralParams()
    # R1 C = 0.11 s (eq. (4)) and R2/R1 = 2 (eq. (5)): exact up to one rounding of each
    # product/quotient, rel 1e-15
    assert ip.r1c == pytest.approx(0.11, rel=1e-15)
    assert ip.feedthrough == pytest.approx(2.0, rel=1e-15)
    # and the same algebra holds for other circuits: R1 C = tau_p/K, R2/R1 = K tau_z/tau_p
    other = IntegralParams(gain=50.0, tau_zero=0.5, tau_pole=10.0)
    assert other.r1c == pytest.approx(0.2, rel=1e-15)
    assert other.feedthrough == pytest.approx(2.5, rel=1e-15)


def test_plant_full_torque_acceleration_printed_eq10() -> None:
    # eq. (10): d(theta')/dt = -2.76 sign(...) when clamped: 0.46 * 6 = 2.76 rad/s^2
    assert PlantParams().max_acceleration == pytest.approx(2.76, rel=1e-15)


def test_amplifier_linear_range_printed_eq8() -> None:
    rng = AmplifierParams().linear_range_rad
    # printed 0.028 rad (2 significant figures: +-5e-4)
    assert abs(rng - 0.028) <= 5e-4
    # printed 5776 arcsec is the *rounded* 0.028 rad converted (0.028 rad = 5775.4 arcsec,
    # within 1 arcsec of the printed integer);
    # the exact 10/356 rad is 5793.9 arcsec.  Printed 5776, computed 5794: the paper rounded
    # theta_max before converting.
    assert abs(0.028 * ARCSEC_PER_RAD - 5776) < 1.0
    assert round(rng * ARCSEC_PER_RAD) == 5794


def test_kg_in_millivolt_per_arcsec_printed_eq7() -> None:
    # 356 V/rad = 1.73 mV/arcsec (3 significant figures: +-5e-3 mV)
    mv_per_arcsec = AmplifierParams().kg / ARCSEC_PER_RAD * 1e3
    assert abs(mv_per_arcsec - 1.73) <= 5e-3


def test_integral_first_allocation_is_identity() -> None:
    lp = LoopParams()
    assert lp.allocation is Allocation.INTEGRAL_FIRST
    assert lp.effective_kg == lp.amplifier.kg
    assert lp.effective_integral == lp.integral


def test_conventional_allocation_moves_the_static_gain_into_the_amplifier() -> None:
    base = LoopParams()
    conv = dataclasses.replace(base, allocation=Allocation.CONVENTIONAL)
    # Wang 1979 section III: amplifier holds the gain, corrections have static gain 1
    assert conv.effective_kg == base.amplifier.kg * base.integral.gain == 356.0 * 200.0
    ie = conv.effective_integral
    assert ie.gain == 1.0
    assert (ie.tau_zero, ie.tau_pole, ie.clamp, ie.form) == (
        base.integral.tau_zero,
        base.integral.tau_pole,
        base.integral.clamp,
        base.integral.form,
    )
    # the loop gain products are unchanged: static Kg K, high-frequency Kg R2/R1 and the
    # integrator gain Kg/(R1 C) (one rounding each: rel 1e-15)
    pairs = [
        (conv.effective_kg * ie.gain, base.effective_kg * base.effective_integral.gain),
        (
            conv.effective_kg * ie.feedthrough,
            base.effective_kg * base.effective_integral.feedthrough,
        ),
        (conv.effective_kg / ie.r1c, base.effective_kg / base.effective_integral.r1c),
    ]
    for a, b in pairs:
        assert a == pytest.approx(b, rel=1e-15)


def test_state_dimension() -> None:
    lead = LoopParams()
    assert lead.derivative.kind is DerivativeKind.LEAD
    assert lead.n_states == 3 + lead.derivative.lead_stages
    pd = LoopParams(derivative=DerivativeParams(kind=DerivativeKind.IDEAL_PD, lead_stages=7))
    assert pd.derivative.n_states == 0
    assert pd.n_states == 3


def test_enum_values_match_config_spelling() -> None:
    assert {m.value for m in Allocation} == {'integral_first', 'conventional'}
    assert {m.value for m in IntegralForm} == {'r3_neglected', 'full'}
    assert {m.value for m in DerivativeKind} == {'ideal_pd', 'lead'}
    assert {m.value for m in Discretization} == {'tustin', 'zoh'}


def test_boundary_values_are_accepted() -> None:
    # closed ends of the documented ranges
    assert LoopParams(sample_period=1e-6, prewarp_frequency=1.0).sample_period == 1e-6
    assert LoopParams(sample_period=1.0, prewarp_frequency=3.0).sample_period == 1.0
    assert DerivativeParams(lead_a=1e6).lead_a == 1e6
    assert DerivativeParams(lead_stages=1).lead_stages == 1
    assert DerivativeParams(lead_stages=12).lead_stages == 12
