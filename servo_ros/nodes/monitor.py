"""Monitor node: Lyapunov function, its derivative and the certified region, live.

For every ``/controller/state`` sample (which carries ``delta = theta - theta_ref``, its rate
and the controller internals ``u_c``, ``q_i``) the monitor builds the analysis state
(core ``analysis_state``), evaluates ``V``, ``dV/dt`` along ``LoopModel.field`` and the
measured ``dV/dt`` from successive samples, and compares ``V`` with ``c*`` (core
``loop_region``), the same code as the offline analysis.  ``c*`` is computed at start-up
(before the monitor subscribes, so the plant does not start without it) and again in the
background when the loop parameters change; the monitor follows the controller's
parameter changes through ``/parameter_events``.

Alarms: WARN while a stage saturates; ERROR (latched) when ``dV/dt > tol`` inside the region
(``tol`` bounds the rounding of ``2 x^T P f``), when the state leaves the region after it had
entered (beyond ``leave_tolerance``), or when V exceeds ``DIVERGE`` times the larger of its
first value and c* (the loop is running away outside any certificate).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import qos_profile_parameter_events
from sensor_msgs.msg import JointState

from servo_ros.core.certify import PMethod, loop_lyapunov, loop_region
from servo_ros.core.config import loop_params
from servo_ros.core.loop import LoopModel, analysis_state
from servo_ros.core.lyapunov import LyapunovFunction
from servo_ros.core.params import LoopParams
from servo_ros.core.region import SearchOptions
from servo_ros.core.schema import specs_for
from servo_ros.nodes.common import (
    CONTROLLER_STATE,
    ERROR,
    LYAPUNOV,
    OK,
    STEP_QOS,
    WARN,
    ServoNode,
    node_main,
    stamp_ns,
)

__all__ = ['DIVERGE', 'LYAPUNOV_NAMES', 'Certificate', 'MonitorNode', 'certify', 'main']

DIVERGE = 100.0
"""V above ``DIVERGE * max(V_first, c*)`` is reported as divergence (two decades: a heuristic
threshold, not a theorem; fast_start, stable in practice, peaks at 3.9 x V_first)."""

LYAPUNOV_NAMES = ['V', 'dVdt_model', 'dVdt_measured', 'c_star', 'inside', 'saturated',
                  'amp_saturated', 'integral_clamped', 'power_saturated', 'dVdt_tolerance']
_EPS = float(np.finfo(np.float64).eps)


@dataclass(frozen=True)
class Certificate:
    """V, the field and c* for one loop (``c_star`` NaN while it is being computed)."""

    params: LoopParams
    lyap: LyapunovFunction
    model: LoopModel
    abs_p: Any
    c_star: float


def certify(params: LoopParams, method: PMethod, directions: int, *, region: bool = True) -> Certificate:
    """Build the certificate of ``params`` (c* only if ``region``; it takes ~2 s for n = 8)."""
    lyap = loop_lyapunov(params, method)
    c = math.nan
    if region:
        c = loop_region(params, lyap, options=SearchOptions(n_directions=directions)).c_star
    return Certificate(params, lyap, LoopModel(params), np.abs(lyap.P), c)


class MonitorNode(ServoNode):
    """The monitor node (see the module docstring)."""

    def __init__(
        self, *, context: rclpy.Context | None = None, cli_args: list[str] | None = None
    ) -> None:
        super().__init__('monitor', context=context, cli_args=cli_args)
        self.cert = certify(*self._setup())
        self._next: Certificate | None = None
        self.alarms: dict[str, dict[str, object]] = {}
        self.v_first: float | None = None
        self.v_max = -math.inf
        self.entered: float | None = None
        self.prev: tuple[int, float] | None = None
        self.sat_now = ''
        self.last: dict[str, float] = {}
        self._idx: dict[str, int] = {}
        self._out = JointState(name=LYAPUNOV_NAMES)
        self.pub = self.create_publisher(JointState, LYAPUNOV, STEP_QOS)
        self.create_subscription(
            ParameterEvent, '/parameter_events', self._on_event, qos_profile_parameter_events
        )
        self.create_subscription(JointState, CONTROLLER_STATE, self._on_state, STEP_QOS)
        self.ready = True

    def _setup(self) -> tuple[LoopParams, PMethod, int]:
        v = self.values
        return loop_params(v), PMethod(v['lyapunov']), int(v['region_directions'])  # type: ignore[arg-type]

    # -- parameters ------------------------------------------------------------------------
    def check(self, values: Any) -> None:
        loop_params(values)

    def apply(self, changed: Sequence[str]) -> None:
        params, method, directions = self._setup()
        self.cert = certify(params, method, directions, region=False)  # V now, c* later
        self.prev = None

        def work() -> None:
            self._next = certify(params, method, directions)

        threading.Thread(target=work, name='region', daemon=True).start()

    def _on_event(self, ev: ParameterEvent) -> None:
        if ev.node != '/controller':
            return
        mine = {p.name for p in specs_for('monitor')}
        prm = [Parameter(p.name, value=parameter_value_to_python(p.value))
               for p in (*ev.new_parameters, *ev.changed_parameters) if p.name in mine]
        if prm and any(self.values.get(p.name) != p.value for p in prm):
            self.set_parameters_atomically(prm)

    # -- samples ---------------------------------------------------------------------------
    def _alarm(self, key: str, t: float, text: str) -> None:
        a = self.alarms.get(key)
        if a is None:
            self.alarms[key] = {'first_t': t, 'count': 1, 'message': text}
            self.get_logger().error(text)
        else:
            a['count'] = int(a['count']) + 1  # type: ignore[call-overload]

    def _on_state(self, msg: JointState) -> None:
        self.count('samples')
        if self._next is not None and self._next.params == self.cert.params:
            self.cert, self._next, self.prev = self._next, None, None
        if not self._idx:
            self._idx = {n: i for i, n in enumerate(msg.name)}
        ix, p, cert = self._idx, msg.position, self.cert
        lead = tuple(p[ix[f'q{i + 1}']] for i in range(cert.params.derivative.n_states))
        x = analysis_state(cert.params, delta=p[ix['delta']], omega=p[ix['delta_rate']],
                           u_c=p[ix['u_c']], lead=lead)[None, :]
        f = cert.model.field(x)
        v = float(cert.lyap.V(x)[0])
        dv = float(cert.lyap.dVdt(x, lambda _x: f)[0])
        tol = 4.0 * x.shape[1] * _EPS * float((np.abs(x) @ cert.abs_p @ np.abs(f).T)[0, 0])
        stamp = stamp_ns(msg.header.stamp)
        t = stamp / 1e9
        dv_meas = math.nan
        if self.prev is not None and stamp > self.prev[0]:
            gap = stamp - self.prev[0]
            dv_meas = (v - self.prev[1]) / (gap / 1e9)
        self.prev = (stamp, v)
        amp, integ = p[ix['amp_saturated']] > 0.5, p[ix['integral_clamped']] > 0.5
        power = abs(p[ix['drive']]) > cert.params.plant.drive_limit
        self.sat_now = ','.join(n for n, s in (('amplifier', amp), ('integral', integ),
                                               ('power', power)) if s)
        if self.sat_now:
            self.count('saturated_samples')
        c = cert.c_star
        inside = v <= c
        if self.v_first is None:
            self.v_first = v
        self.v_max = max(self.v_max, v)
        if inside:
            if self.entered is None:
                self.entered = t
            if dv > tol:
                self._alarm('dvdt_positive_inside', t, f'dV/dt = {dv:.6g} > 0 inside the '
                            f'certified region (V = {v:.6g} <= c* = {c:.6g}) at t = {t:.4f} s')
        elif self.entered is not None and v > c * (1.0 + float(self.values['leave_tolerance'])):  # type: ignore[arg-type]
            self._alarm('left_region', t, f'left the certified region at t = {t:.4f} s '
                        f'(V = {v:.6g} > c* = {c:.6g}, entered at t = {self.entered:.4f} s)')
        ref = max(self.v_first, c if math.isfinite(c) else 0.0)
        if ref > 0.0 and v > DIVERGE * ref:
            self._alarm('diverging', t, f'diverging: V = {v:.6g} > {DIVERGE:g} x {ref:.6g} '
                        f'(outside any certificate) at t = {t:.4f} s')
        row = [v, dv, dv_meas, c, float(inside), float(bool(self.sat_now)), float(amp),
               float(integ), float(power), tol]
        self.last = dict(zip(LYAPUNOV_NAMES, row, strict=True))
        self._out.header.stamp = msg.header.stamp
        self._out.position = row
        self.pub.publish(self._out)

    def health(self) -> tuple[int, str, dict[str, object]]:
        vals: dict[str, object] = {'c_star': self.cert.c_star, **self.last,
                                   'max_V': self.v_max, 'alarms': ','.join(self.alarms)}
        if self.alarms:
            return ERROR, '; '.join(str(a['message']) for a in self.alarms.values()), vals
        if self.sat_now:
            return WARN, f'saturated: {self.sat_now}', vals
        return OK, 'inside the certified region' if self.last.get('inside') else 'ok', vals

    def summary(self) -> dict[str, object]:
        return {
            'c_star': self.cert.c_star,
            'V_first': self.v_first,
            'max_V': self.v_max if self.v_first is not None else None,
            'V_last': self.last.get('V'),
            'entered_region_at_s': self.entered,
            'alarms': self.alarms,
        }


def main() -> int:
    """Entry point ``monitor``."""
    return node_main(MonitorNode, 'monitor')


if __name__ == '__main__':
    raise SystemExit(main())
