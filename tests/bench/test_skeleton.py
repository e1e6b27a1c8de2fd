"""The same-graph skeleton (``tools/bench/skeleton_nodes.py``, run by ``skeleton.py``) runs
its protocol to the end.

Behaviour only, never a rate: the run completes, every role took part in every step, the
recorder received every per-sample message, and the payloads have the real nodes' sizes.
"""

from __future__ import annotations

import pytest

from servo_ros.cdr import decode_joint_state
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    JOINT_STATES,
    LYAPUNOV,
    REFERENCE,
    TRACKING,
)
from servo_ros.nodes.reference import AHEAD
from tools.bench.skeleton_nodes import ROLES, payloads, stamp_of, stamper

STEPS = 300


def test_payloads_have_the_loop_layouts_and_only_the_stamp_changes() -> None:
    p = payloads()
    # the sizes a real lockstep run of large_step records (5 lead stages)
    sizes = {
        'joint_state': 92,
        'reference': 92,
        'command': 68,
        'controller_state': 316,
        'lyapunov': 284,
        'clock': 12,
    }
    assert {k: len(getattr(p, k)) for k in sizes} == sizes
    stamped = stamper(p.controller_state)(12_345_000_000 + 678)
    assert len(stamped) == len(p.controller_state)
    assert stamp_of(stamped) == 12_345_000_678
    assert decode_joint_state(stamped)[0] == 12_345_000_678
    assert stamped[12:] == p.controller_state[12:]


@pytest.mark.ros
def test_every_role_counts_every_step() -> None:
    from tools.bench.skeleton import run_skeleton

    res = run_skeleton(steps=STEPS)
    assert res['steps'] == STEPS
    assert res['steps_by_role'] == dict.fromkeys(ROLES, STEPS)
    per_step = (JOINT_STATES, CLOCK, COMMAND, CONTROLLER_STATE, LYAPUNOV)
    got = res['messages_by_topic']
    assert {t: got[t] for t in per_step} == dict.fromkeys(per_step, STEPS)
    assert got[REFERENCE] == STEPS + AHEAD  # published ahead of the last clock
    assert got[TRACKING] == 1
    assert set(res['cpu_us_per_step']) == {*ROLES, 'total'}
    assert res['plant_counters'].get('ignored', 0) == 0
