"""Tests of the parameter table (servo_ros.core.schema)."""

from __future__ import annotations

import re

import pytest

from servo_ros.core.config import loop_params, profile_params
from servo_ros.core.params import Allocation, DerivativeKind, Discretization, IntegralForm
from servo_ros.core.reference import ProfileKind
from servo_ros.core.schema import NODES, PARAMETERS, ParamSpec, spec, specs_for


def test_names_are_unique() -> None:
    names = [p.name for p in PARAMETERS]
    assert len(names) == len(set(names))


@pytest.mark.parametrize('p', PARAMETERS, ids=lambda p: p.name)
def test_default_lies_in_its_range_or_choices(p: ParamSpec) -> None:
    d = p.default
    if isinstance(d, bool):
        assert p.lo is None
        assert p.hi is None
    elif isinstance(d, int | float):
        assert p.lo is not None
        assert p.hi is not None
        assert p.lo <= p.hi
        assert p.lo <= d <= p.hi
        if isinstance(d, int):
            assert float(p.lo).is_integer()
            assert float(p.hi).is_integer()
    elif isinstance(d, str):
        if p.choices:
            assert d in p.choices
            assert len(set(p.choices)) == len(p.choices)
    else:
        assert isinstance(d, tuple)
        assert all(isinstance(x, float) for x in d)


@pytest.mark.parametrize('p', PARAMETERS, ids=lambda p: p.name)
def test_spec_metadata(p: ParamSpec) -> None:
    assert p.nodes
    assert set(p.nodes) <= set(NODES)
    assert len(set(p.nodes)) == len(p.nodes)
    assert p.doc
    assert p.unit == '' or re.fullmatch(r'\[.+\]\*?', p.unit)
    assert spec(p.name) is p
    for node in p.nodes:
        assert p in specs_for(node)
    if p.choices:
        assert isinstance(p.default, str)


def test_unknown_name_is_a_key_error() -> None:
    with pytest.raises(KeyError):
        spec('no_such_parameter')


def test_choices_are_the_enum_values() -> None:
    assert set(spec('allocation').choices) == {m.value for m in Allocation}
    assert set(spec('derivative').choices) == {m.value for m in DerivativeKind}
    assert set(spec('integral_form').choices) == {m.value for m in IntegralForm}
    assert set(spec('discretization').choices) == {m.value for m in Discretization}
    assert set(spec('profile').choices) == {m.value for m in ProfileKind}


def test_defaults_build_a_valid_loop_and_profile() -> None:
    for node in ('plant', 'controller', 'monitor'):
        values = {p.name: p.default for p in specs_for(node)}
        lp = loop_params(values)
        assert lp.sample_period == spec('sample_period').default
        assert lp.prewarp_frequency == spec('prewarp_frequency').default
    ref = {p.name: p.default for p in specs_for('reference')}
    assert profile_params(ref).kind is ProfileKind.HOLD


def test_loop_parameters_are_shared_by_plant_controller_and_monitor() -> None:
    # the nodes must see one loop: every parameter loop_params reads is declared by all three
    for name in (
        'km_over_j', 'drive_limit', 'kg', 'amplifier_limit', 'derivative', 'td', 'lead_a',
        'lead_t', 'lead_stages', 'integral_gain', 'tau_zero', 'tau_pole', 'integral_clamp',
        'integral_form', 'allocation', 'sample_period', 'discretization', 'prewarp_frequency',
        'computation_delay',
    ):  # fmt: skip
        assert {'plant', 'controller', 'monitor'} <= set(spec(name).nodes), name


def test_printed_values_are_the_defaults() -> None:
    # Wang 1979: Km/J = 0.46, Kg = 356 (eq. (3), (7)); G(s) = 200 (0.22 s + 1)/(22 s + 1);
    # clamp 6 V (eq. (6)); amplifier +-10 V (eq. (8)); Td = 0.1 s
    printed = {
        'km_over_j': 0.46, 'kg': 356.0, 'integral_gain': 200.0, 'tau_zero': 0.22,
        'tau_pole': 22.0, 'integral_clamp': 6.0, 'amplifier_limit': 10.0, 'td': 0.1,
        'drive_limit': 6.0, 'lead_stages': 5,
    }  # fmt: skip
    for name, value in printed.items():
        assert spec(name).default == value, name
