"""``ros2 param`` on the controller of a running loop (lockstep, issue 9 item 5).

The loop tracks a sine (``sine_tracking``), so the misalignment ``delta`` never decays to
zero and the controller's published state shows its gain: below the amplifier limit
``u_amp = kg * delta`` (integral-first allocation), so ``u_amp / delta`` is the gain the
controller actually uses, read from ``ros2 topic echo``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest
import yaml

from .helpers import Loop, Ros2, start_loop

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(1800)]

NODE = '/controller'


@pytest.fixture(scope='module')
def loop(ros2_module: Ros2) -> Iterator[Loop]:
    lp = start_loop(ros2_module, 'sine_tracking', mode='lockstep')
    ros2_module.wait_nodes([NODE], alive=lp.check_alive)
    yield lp
    lp.stop()


def _config_kg(ros: Ros2) -> float:
    doc = yaml.safe_load((ros.share / 'config' / 'servo_loop.yaml').read_text())
    return float(doc['/**']['ros__parameters']['kg'])


def _get(ros: Ros2, name: str) -> str:
    out = ros.param('get', NODE, name).stdout.strip()
    assert out.startswith(('Double value is: ', 'String value is: ', 'Integer value is: ')), out
    return out.split(': ', 1)[1]


def _gain_in_use(ros: Ros2) -> float:
    """``u_amp / delta`` of the next ``/controller/state`` sample."""
    out = ros.run(
        'topic',
        'echo',
        '--once',
        '--no-lost-messages',
        '/controller/state',
        'sensor_msgs/msg/JointState',
        timeout=120.0,
    ).stdout
    msg: dict[str, Any] = next(d for d in yaml.safe_load_all(out) if d is not None)
    vals = dict(zip(msg['name'], msg['position'], strict=True))
    assert vals['amp_saturated'] == 0.0, vals
    assert abs(vals['delta']) > 1e-12, vals  # the sine keeps it well away from 0
    return float(vals['u_amp'] / vals['delta'])


def test_ros2_param_list(ros2_module: Ros2, loop: Loop) -> None:
    names = set(ros2_module.param('list', NODE).stdout.split())
    assert {'kg', 'lead_a', 'lead_t', 'integral_gain', 'mode', 'stale_timeout'} <= names
    assert 'use_sim_time' in names  # rclpy's own


def test_ros2_param_get_reads_the_shipped_config(ros2_module: Ros2, loop: Loop) -> None:
    assert float(_get(ros2_module, 'kg')) == _config_kg(ros2_module)
    assert _get(ros2_module, 'mode') == 'lockstep'
    out = ros2_module.param('get', NODE, 'use_sim_time').stdout
    assert 'Boolean value is: True' in out


def test_ros2_param_describe(ros2_module: Ros2, loop: Loop) -> None:
    out = ros2_module.param('describe', NODE, 'kg', 'sample_period').stdout
    kg, period = out.split('Parameter name: sample_period')
    assert 'Type: double' in kg
    assert 'gain Kg [V/rad]' in kg
    assert 'Min value: 1e-06' in kg
    assert 'Max value: 1000000000.0' in kg
    assert 'Read only: true' not in kg
    assert 'Read only: true' in period


def test_ros2_param_set_kg_takes_effect(ros2_module: Ros2, loop: Loop) -> None:
    ros = ros2_module
    kg0 = _config_kg(ros)
    assert math.isclose(_gain_in_use(ros), kg0, rel_tol=1e-9)
    try:
        res = ros.param('set', NODE, 'kg', '400.0')
        assert res.stdout.strip() == 'Set parameter successful', res.stdout + res.stderr
        assert float(_get(ros, 'kg')) == 400.0
        assert math.isclose(_gain_in_use(ros), 400.0, rel_tol=1e-9)
        loop.check_alive()
    finally:
        ros.param('set', NODE, 'kg', repr(kg0))
    assert math.isclose(_gain_in_use(ros), kg0, rel_tol=1e-9)


@pytest.mark.parametrize(
    ('name', 'value', 'reason'),
    [
        # refused by rclpy against the descriptor the node declares
        ('kg', '-5.0', 'Parameter kg out of range Min: 1e-06, Max: 1000000000.0, value: -5.0'),
        ('kg', 'fast', "Wrong parameter type, expected 'Type.DOUBLE' got 'Type.STRING'"),
        ('kg', '400', "Wrong parameter type, expected 'Type.DOUBLE' got 'Type.INTEGER'"),
        ('sample_period', '0.002', 'Trying to set a read-only parameter: sample_period.'),
        # refused by the node: a valid number that makes no valid loop
        ('tau_pole', '0.1', "parameter 'tau_pole' = 0.1 is out of range: must be > tau_zero"),
    ],
)
def test_ros2_param_set_refused_with_the_reason(
    ros2_module: Ros2, loop: Loop, name: str, value: str, reason: str
) -> None:
    before = _get(ros2_module, name)
    res = ros2_module.param('set', NODE, name, value)
    assert res.stderr.strip().startswith('Setting parameter failed: '), res.stdout + res.stderr
    assert reason in res.stderr, res.stderr
    assert _get(ros2_module, name) == before
    loop.check_alive()


def test_ros2_param_dump(ros2_module: Ros2, loop: Loop) -> None:
    out = ros2_module.param('dump', NODE).stdout
    doc = yaml.safe_load(out)
    params = doc[NODE]['ros__parameters']
    assert params['kg'] == float(_get(ros2_module, 'kg'))
    assert params['mode'] == 'lockstep'
    assert params['use_sim_time'] is True
    assert params['lead_stages'] == 5


def test_ctrl_c_stops_the_loop(ros2_module: Ros2, loop: Loop) -> None:
    codes = loop.stop()
    assert codes == [0] * len(codes), loop.output()[-4000:]
    assert not [p for p in ros2_module.processes() if 'ros2-daemon' not in p[1]]
