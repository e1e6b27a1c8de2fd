"""servo-ros run's domain: one no other DDS participant on this machine uses, or the pinned one
with a word about who else is on it (servo_ros.ros.domain.choose_domain)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from servo_ros.errors import ConfigError, TransportError
from servo_ros.ros import domain
from servo_ros.ros.domain import allocate_domain, choose_domain, domain_ports_in_use

pytestmark = pytest.mark.ros

PARTICIPANT = (
    'import rclpy, sys, time\n'
    'ctx = rclpy.Context(); rclpy.init(context=ctx, domain_id=int(sys.argv[1]))\n'
    "node = rclpy.create_node('intruder', context=ctx)\n"
    "print('ready', flush=True); time.sleep(120)\n"
)


def test_a_domain_with_another_participant_is_not_chosen(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    did, lock = allocate_domain()  # free now; released so that only the intruder makes it busy
    lock.close()
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    p = subprocess.Popen(
        [sys.executable, '-c', PARTICIPANT, str(did)], stdout=subprocess.PIPE, env=env, text=True
    )
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == 'ready'
        t_end = time.monotonic() + 30
        while not domain_ports_in_use(did):  # the participant has bound its ports
            assert time.monotonic() < t_end, 'the participant bound no port'
            time.sleep(0.05)
        monkeypatch.setattr(domain, 'DOMAIN_RANGE', (did, did))
        with pytest.raises(TransportError, match='1 with other DDS participants'):
            choose_domain()
        pinned = choose_domain(did)  # pinned: taken, and the reason says who is there
        try:
            assert pinned.domain_id == did and pinned.others >= 1
            assert 'share this graph' in pinned.reason
        finally:
            pinned.lock.close()
    finally:
        p.kill()
        p.wait()


def test_free_choice_says_why_and_holds_its_lock() -> None:
    c = choose_domain()
    try:
        assert c.reason.startswith('free: no other DDS participant')
        assert domain_ports_in_use(c.domain_id) == []
        with pytest.raises(TransportError, match='in use by another servo_ros run'):
            choose_domain(c.domain_id)
    finally:
        c.lock.close()


@pytest.mark.parametrize('bad', [-1, 233, 500])
def test_pinned_domain_out_of_range(bad: int) -> None:
    with pytest.raises(ConfigError, match=r'allowed \[0, 232\]'):
        choose_domain(bad)
