"""The shipped Foxglove layout (config/foxglove/servo_loop.json) refers only to what exists.

Every topic is one the bridge advertises (its channel names, from servo_ros.interface via the
recorded topics), every ``position[i]`` of a named-signal topic is the entry the series label
names in the layout the nodes publish for the shipped loop (servo_ros.core.signals), and the
panel tree and ``configById`` agree.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from servo_ros.core.config import config_dir, load_scenario
from servo_ros.core.signals import LYAPUNOV_NAMES, TABLE, controller_state_names
from servo_ros.interface import CONTROLLER_STATE, DIAGNOSTICS, LYAPUNOV, resolve

LAYOUT = config_dir() / 'foxglove' / 'servo_loop.json'
PATH = re.compile(r'^(?P<topic>/[\w/]+)\.(?P<field>position|velocity|effort)\[(?P<i>\d+)\]'
                  r'(?P<mods>(\.@\w+(\([-+.\deE]+\))?)*)$')  # fmt: skip
MODIFIER = re.compile(r'\.@(\w+)(?:\(([^)]*)\))?')
MODIFIERS = {'abs', 'log10', 'degrees', 'mul'}  # the FoxQL functions the layout may use
PANELS = {'Plot', 'DiagnosticSummary', 'DiagnosticStatusPanel', 'Parameters'}


def _layout() -> dict[str, Any]:
    return json.loads(LAYOUT.read_text())


def _leaves(node: Any) -> Iterator[str]:
    if isinstance(node, str):
        yield node
        return
    assert set(node) >= {'first', 'second', 'direction'}, node
    assert node['direction'] in ('row', 'column')
    assert 0 < node.get('splitPercentage', 50) < 100
    yield from _leaves(node['first'])
    yield from _leaves(node['second'])


def _series() -> list[tuple[str, dict[str, Any]]]:
    doc = _layout()
    return [
        (pid, s)
        for pid, cfg in doc['configById'].items()
        if pid.startswith('Plot!')
        for s in cfg['paths']
    ]


def _advertised() -> set[str]:
    pytest.importorskip('rclpy')
    from servo_ros.interface import RECORDED_TOPICS

    return {resolve(t.name) for t in RECORDED_TOPICS}


def test_the_layout_is_a_foxglove_layout_file() -> None:
    doc = _layout()
    assert set(doc) >= {'configById', 'layout', 'globalVariables', 'userNodes'}
    leaves = list(_leaves(doc['layout']))
    assert sorted(leaves) == sorted(doc['configById'])  # every panel placed once, none lost
    assert {pid.partition('!')[0] for pid in leaves} == PANELS


def test_every_topic_is_one_the_bridge_advertises() -> None:
    channels = _advertised()
    topics = {PATH.match(s['value'])['topic'] for _, s in _series()}  # type: ignore[index]
    diag = [
        cfg['topicToRender']
        for pid, cfg in _layout()['configById'].items()
        if pid.startswith('Diagnostic')
    ]
    assert diag and set(diag) == {DIAGNOSTICS}
    assert topics | set(diag) <= channels, (topics | set(diag)) - channels


@pytest.mark.parametrize('scenario', ['large_step', 'default', 'sine_tracking', 'conventional'])
def test_every_indexed_field_is_the_signal_its_label_names(scenario: str) -> None:
    n_lead = load_scenario(scenario).loop.derivative.n_states
    layouts = {
        resolve(CONTROLLER_STATE): controller_state_names(n_lead),
        resolve(LYAPUNOV): LYAPUNOV_NAMES,
    }
    seen: set[str] = set()
    for pid, s in _series():
        m = PATH.match(s['value'])
        assert m, f'{pid}: {s["value"]!r} is not a topic.field[index] path'
        for name, arg in MODIFIER.findall(m['mods']):
            assert name in MODIFIERS, f'{pid}: @{name}'
            assert (name == 'mul') == bool(arg), f'{pid}: @{name}({arg})'
        topic, i = m['topic'], int(m['i'])
        names = layouts.get(topic)
        if names is None:  # a table topic: one joint, entry 0
            assert i == 0, f'{pid}: {s["value"]} (only {TABLE!r} on {topic})'
            continue
        assert m['field'] == 'position', f'{pid}: {s["value"]}'
        assert i < len(names), f'{pid}: {s["value"]} beyond {len(names)} entries'
        label = s['label'].split()[0]
        assert names[i] == label, f'{pid}: {s["value"]} is {names[i]!r}, labelled {label!r}'
        seen.add(label)
    wanted = {'delta', 'u_amp', 'u1', 'u2', 'u_c', 'amp_saturated', 'integral_clamped'}
    wanted |= {'V', 'dVdt_model', 'dVdt_measured', 'c_star', 'inside', 'power_saturated'}
    assert wanted <= seen, wanted - seen


def test_the_error_is_delta_in_arcseconds() -> None:
    from servo_ros.core.simulate import ARCSEC

    factors = [
        float(arg)
        for _, s in _series()
        if '[arcsec]' in s['label'] or 'arcsec]' in s['label']
        for name, arg in MODIFIER.findall(s['value'])
        if name == 'mul'
    ]
    assert len(factors) == 2  # the error and its log10
    assert factors == pytest.approx([1.0 / ARCSEC] * 2, rel=1e-12)


def test_setup_installs_the_layout() -> None:
    setup = (Path(__file__).parents[1] / 'setup.py').read_text()
    assert "'/config/foxglove', sorted(glob('config/foxglove/*.json'))" in setup
