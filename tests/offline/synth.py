"""Synthetic loop bags from an offline simulation (tests, benchmarks, format checks).

The layout is the one the nodes publish (:mod:`servo_ros.core.signals`); the values come from
:func:`servo_ros.core.simulate.simulate` and the monitor's formulas, so a synthetic bag of a
scenario should pass or fail ``check`` exactly as a recorded one does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from servo_ros.bag import BagWriter
from servo_ros.cdr import encode_clock, encode_diagnostic_status, encode_joint_state
from servo_ros.core.certify import loop_lyapunov, loop_region
from servo_ros.core.config import load_scenario
from servo_ros.core.loop import LoopModel
from servo_ros.core.region import SearchOptions
from servo_ros.core.signals import LYAPUNOV_NAMES, TABLE, controller_state_names
from servo_ros.core.simulate import simulate
from servo_ros.core.verdict import moving, predicted_tracking_error
from servo_ros.interface import TRACKING, resolve, status_name
from servo_ros.offline.record import TOPICS

__all__ = ['write_simulated_bag']

JS = 'sensor_msgs/msg/JointState'


def write_simulated_bag(
    scenario: str,
    parent: str | Path,
    name: str,
    *,
    duration: float | None = None,
    repeat: int = 1,
) -> Path:
    """Simulate ``scenario`` and write it as a loop bag ``parent/name``; returns its path.

    ``repeat`` > 1 writes the run that many times back to back (stamps continue), to make
    large bags for throughput measurements.
    """
    scn = load_scenario(scenario, duration=duration)
    loop = scn.loop
    tr = simulate(
        loop, theta0=scn.theta0, omega0=scn.omega0, profile=scn.profile, duration=scn.duration
    )
    lyap = loop_lyapunov(loop)
    c_star = loop_region(loop, lyap, options=SearchOptions(n_directions=1024, n_verify=0)).c_star
    v = lyap.V(tr.x)
    dv = lyap.dVdt(tr.x, LoopModel(loop).field)
    h_ns = round(loop.sample_period * 1e9)
    n = tr.steps
    names = controller_state_names(loop.derivative.n_states)
    omega_ref = tr.omega - tr.x[:, 1] / 10.0
    with BagWriter(Path(parent), name, custom_data={'servo_ros.scenario': scenario}) as w:
        for topic in ('state', 'command', 'controller', 'reference', 'lyapunov'):
            w.add_topic(TOPICS[topic], JS)
        w.add_topic(TOPICS['clock'], 'rosgraph_msgs/msg/Clock')
        if moving(tr.theta_ref):  # the Han 1999 figures, as the reference node publishes them
            ref = scn.values['reference']
            l, eps_r = float(ref['tracking_period']), float(ref['tracking_eps_r'])  # type: ignore[arg-type]
            pred = predicted_tracking_error(loop, scn.profile, l, eps_r)
            if pred is not None:
                w.add_topic(TOPICS['tracking'], 'diagnostic_msgs/msg/DiagnosticStatus')
                st = {
                    'level': 0,
                    'name': status_name(resolve(TRACKING)),
                    'message': 'Han 1999 figures',
                    'hardware_id': 'turntable',
                    'values': {
                        'l': repr(l),
                        'eps_r': repr(eps_r),
                        'predicted_max_error': repr(pred),
                    },
                }
                w.write(TOPICS['tracking'], encode_diagnostic_status(st), 0, 0)
        for r in range(repeat):
            for k in range(n):
                s = (r * n + k) * h_ns
                w.write(TOPICS['clock'], encode_clock(s), s, s)
                w.write(
                    TOPICS['state'],
                    encode_joint_state(
                        s, [TABLE], [tr.theta[k]], [tr.omega[k]], [tr.applied[k - 1] if k else 0.0]
                    ),
                    s,
                    s,
                )
                w.write(
                    TOPICS['reference'],
                    encode_joint_state(s, [TABLE], [tr.theta_ref[k]], [omega_ref[k]], [0.0]),
                    s,
                    s,
                )
                w.write(
                    TOPICS['command'], encode_joint_state(s, [TABLE], (), (), [tr.drive[k]]), s, s
                )
                ctl = [
                    tr.u_amp[k],
                    tr.u1[k],
                    tr.u2[k],
                    tr.u_c[k],
                    *tr.lead[k],
                    float(tr.amp_sat[k]),
                    float(tr.int_sat[k]),
                    tr.error[k],
                    tr.omega[k] - omega_ref[k],
                    tr.drive[k],
                ]
                w.write(TOPICS['controller'], encode_joint_state(s, names, ctl), s, s)
                lv = [
                    v[k],
                    dv[k],
                    np.nan,
                    c_star,
                    float(v[k] <= c_star),
                    float(tr.amp_sat[k] or tr.int_sat[k]),
                    float(tr.amp_sat[k]),
                    float(tr.int_sat[k]),
                    float(tr.power_sat[k]),
                    0.0,
                ]
                w.write(TOPICS['lyapunov'], encode_joint_state(s, LYAPUNOV_NAMES, lv), s, s)
    return Path(parent) / name
