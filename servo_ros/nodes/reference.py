"""Reference node: theta_ref(t) for every sample, published ahead, and the Han 1999 figures.

The reference of sample k is ``Profile.sample(k h)``, exactly the call of ``simulate``: a
known function of k (the profile parameters are read-only), so it is published
:data:`AHEAD` samples ahead of the newest sample the node has seen and never sits on the
critical path of a step.  Lockstep: t_0 .. t_AHEAD go out at start-up; on ``/clock`` t_k the
node publishes every sample up to t_{k+AHEAD}.  Real time (no ``/clock``): the same, driven
by the table states (the first one fixes the stamp of sample 0).

``/clock`` is validated (:mod:`~servo_ros.ros.clockwatch`) more strictly than in the other
nodes: the run starts at 0, and a real clock moves at most :data:`MAX_JUMP` samples past the
last one taken.  With our controller, which waits for the reference of each sample, it is
never more than ``AHEAD + 1``; a controller of the user's need not wait, and its plant runs
on while this node is starved.  Every sample not yet published goes out, late ones
included, at most one history (``STEP_DEPTH``) at once; older ones are counted ``skipped``.
A clock that goes back (``rejected.clock_past``: backwards, zero), jumps further
ahead (``rejected.clock_future``: 1000 s ahead, 2**31 s) or cannot be read
(``rejected.clock_malformed``) is counted and not taken; the references keep following the
real clock.  A stalled clock is counted (``clock_stalls``); both make ``/diagnostics``
WARN.  ``/reference`` is
transient local (keep last 1000), so a controller that joins late still gets them.  Off the
critical path the node handles its input in batches (``batch_wait``).

The Han 1999 tracking figures of the active profile (nu, omega_s, the predicted error bound)
are computed once, before the run, for the loop actually running (its parameters are read from
the controller's parameter service) and published on ``/diagnostics`` and on the latched
``/reference/tracking`` (diagnostic_msgs/DiagnosticStatus).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState

from servo_ros.cdr import JointStateWire
from servo_ros.core.analysis import closed_loop_response
from servo_ros.core.config import coerce, loop_params, profile_params
from servo_ros.core.params import LoopParams
from servo_ros.core.reference import Profile
from servo_ros.core.schema import specs_for
from servo_ros.core.tracking import tracking_spec
from servo_ros.errors import ServoError
from servo_ros.interface import JOINT_STATES, NS_PER_S, REFERENCE, TRACKING, status_name
from servo_ros.ros.bus import LocalBus
from servo_ros.ros.clockwatch import ClockWatch, run_end_ns
from servo_ros.ros.node import OK, WARN, ServoNode, key_values, node_main
from servo_ros.ros.qos import LATCHED_QOS, NEWEST_QOS, REFERENCE_QOS, STEP_DEPTH

__all__ = ['AHEAD', 'MAX_JUMP', 'ReferenceNode', 'main', 'tracking_figures']

_LOOP_NAMES = [p.name for p in specs_for('controller')]
AHEAD = STEP_DEPTH // 4
"""Samples published ahead of the newest one seen (250: 0.25 s at 1 kHz).

Well inside the transient-local history (``STEP_DEPTH`` = 1000): a reader that is up to the
plant's flow window (500 samples) behind still finds every reference it has not received."""
MAX_JUMP = STEP_DEPTH - AHEAD
"""Samples a lockstep ``/clock`` may advance at once (750): the samples it makes due, up to
``AHEAD`` past it, then fill one history.  Measured with an external PD under load: the
plant ran 564 samples past a starved reference node, whose clocks were then refused (with
``AHEAD + 1`` as the limit) until it resynced, and those references were never published."""
BATCH_WAIT = 0.004
"""Input is handled in batches at most this old [s] (wall): far less than AHEAD samples at any
rate the loop reaches."""
READY_WAIT = 10.0
"""The node reports ready once the Han 1999 figures are out, or after this long [s] (wall)
without a controller to read the loop from: the figures are computed before the run so that
they never delay a sample."""


def tracking_figures(
    profile: Profile, loop: LoopParams, *, l: float, eps_r: float
) -> dict[str, Any]:
    """Han 1999 figures of ``profile`` on [0, l] for the closed loop of ``loop``.

    Returns the key figures (nu, omega_s [rad/s], omega_h [rad/s], predicted_max_error
    [rad], error_budget [rad], ...); ``{'error': reason}`` when the method does not apply.
    """

    def r_of_t(t: Any) -> Any:
        ta = np.asarray(t, dtype=np.float64)
        flat = [profile.sample(float(x))[0] for x in ta.ravel()]
        return np.asarray(flat, dtype=np.float64).reshape(ta.shape)

    try:
        s = tracking_spec(r_of_t, l, eps_r, lambda w: closed_loop_response(loop, w))
    except ServoError as exc:
        return {'error': str(exc)}
    keys = (
        'l',
        'eps_r',
        'rmax',
        'tolerance',
        'nu',
        'nu_reason',
        'n_eval',
        'omega',
        'omega_s',
        'omega_h',
        'bandwidth_ok',
        'truncation_error',
        'harmonic_error',
        'predicted_max_error',
        'error_budget',
        'bound_eq16',
        'bound_eq17',
        'eq16_met',
        'eq17_met',
        'meets_spec',
    )
    out = {k: getattr(s, k) for k in keys}
    out['notes'] = ' | '.join(s.notes)
    return out


class ReferenceNode(ServoNode):
    """The reference node (see the module docstring)."""

    def __init__(
        self,
        *,
        context: rclpy.Context | None = None,
        cli_args: list[str] | None = None,
        bus: LocalBus | None = None,
    ) -> None:
        super().__init__('reference', context=context, cli_args=cli_args, bus=bus)
        v = self.values
        self.profile = profile_params(v)
        self.h = float(v['sample_period'])  # type: ignore[arg-type]
        self.h_ns = round(self.h * NS_PER_S)
        self.lockstep = v['mode'] == 'lockstep'
        self.next_k = 0
        self.stamp0: int | None = 0 if self.lockstep else None
        wire = JointStateWire(['table'], 1, 1, 1)  # raw CDR (servo_ros.cdr)
        self._encode, self._decode = wire.encode, wire.decode
        self.pub, self._send = self.sample_publisher(JointState, REFERENCE, REFERENCE_QOS)
        self.track_pub = self.create_publisher(DiagnosticStatus, TRACKING, LATCHED_QOS)
        self.batch_wait = BATCH_WAIT
        if self.lockstep:
            self.clock_watch = ClockWatch(
                self.count,
                end_ns=run_end_ns(v),
                origin_ns=0,
                max_jump_ns=MAX_JUMP * self.h_ns,
                rate=0.0,
            )
            self.watch_clock(always=True)  # -> on_clock
            self._publish(AHEAD)
        else:
            self.sample_subscription(JointState, JOINT_STATES, self._on_state, NEWEST_QOS)
        self._client = AsyncParameterClient(self, 'controller')
        self._asked = False
        self._result: dict[str, Any] | None = None
        self._tracking: DiagnosticStatus | None = None
        self._sent = False
        self._t_created = time.perf_counter()
        self.deadline = self._t_created

    def _publish(self, k_to: int) -> None:
        """Publish every sample up to ``k_to`` not published yet (one message each).

        At most ``STEP_DEPTH`` at once (a reader's history): older ones are ``skipped``.
        """
        k0 = max(self.next_k, k_to + 1 - STEP_DEPTH)
        if k0 > k_to:
            return
        if k0 > self.next_k:
            self.count('skipped', k0 - self.next_k)
        s0 = self.stamp0 or 0
        sample, h, h_ns, publish = self.profile.sample, self.h, self.h_ns, self._send
        encode = self._encode
        for k in range(k0, k_to + 1):
            th, om, ac = sample(k * h)
            publish(encode(s0 + k * h_ns, (th,), (om,), (ac,)))
        self.count('published', k_to + 1 - k0)
        self.next_k = k_to + 1

    def on_clock(self, t_ns: int) -> None:
        """Lockstep: an accepted ``/clock`` t_k; publish up to t_{k+AHEAD}."""
        k = (t_ns + self.h_ns // 2) // self.h_ns
        self._publish(k + AHEAD)

    def _on_state(self, data: bytes) -> None:
        try:
            s = self._decode(data)[0]
        except ValueError:
            self.count('malformed_states')
            return
        if self.stamp0 is None:
            self.stamp0 = s
        k = (s - self.stamp0 + self.h_ns // 2) // self.h_ns
        self._publish(k + AHEAD)

    # -- Han 1999 figures -----------------------------------------------------------------
    def _got_loop(self, future: Any) -> None:
        try:
            vals = [parameter_value_to_python(x) for x in future.result().values]
            if len(vals) != len(_LOOP_NAMES):  # an external controller has other parameters
                msg = f'it does not declare all of {", ".join(_LOOP_NAMES)} (not ours?)'
                raise ValueError(msg)
            spec = {p.name: p for p in specs_for('controller')}
            loop = loop_params(
                {n: coerce(spec[n], x) for n, x in zip(_LOOP_NAMES, vals, strict=True)}
            )
        except Exception as exc:
            self._result = {'error': f'cannot read the controller parameters: {exc}'}
            return
        v = self.values

        def work() -> None:
            self._result = tracking_figures(
                self.profile,
                loop,
                l=float(v['tracking_period']),  # type: ignore[arg-type]
                eps_r=float(v['tracking_eps_r']),  # type: ignore[arg-type]
            )

        threading.Thread(target=work, name='tracking', daemon=True).start()

    def poll(self, now: float) -> None:
        self.deadline = now + 0.05
        if not self.ready and now - self._t_created > READY_WAIT:
            self.ready = True  # no controller to ask: run without the figures
        if not self._asked and self._client.services_are_ready():
            self._asked = True
            self._client.get_parameters(_LOOP_NAMES).add_done_callback(self._got_loop)
        if self._result is not None and self._tracking is None:
            r = self._result
            ok = 'error' not in r and bool(r.get('meets_spec'))
            if 'error' in r:
                msg = 'Han 1999 figures not available: ' + str(r['error'])
            else:
                msg = (
                    f'Han 1999: nu = {r["nu"]}, omega_s = {r["omega_s"]} rad/s, predicted '
                    f'max error = {r["predicted_max_error"]:.4g} rad, spec '
                    f'{"met" if ok else "not met"}'
                )
            level = OK if ok or 'error' in r else WARN
            self._tracking = DiagnosticStatus(
                level=bytes([level]),
                name=status_name(self.get_fully_qualified_name()) + '/tracking',
                message=msg,
                hardware_id='turntable',
                values=key_values(r),
            )
            self.track_pub.publish(self._tracking)
            self.get_logger().debug(msg)
            self.ready = True
            self.publish_diagnostics(now, force=True)
            self.deadline = math.inf

    def extra_status(self) -> list[DiagnosticStatus]:
        if self._tracking is None or self._sent:
            return []
        self._sent = True
        return [self._tracking]

    def health(self) -> tuple[int, str, dict[str, object]]:
        vals: dict[str, object] = {'profile': self.profile.kind.value, 'next_sample': self.next_k}
        skipped = self.count_of('skipped')
        if skipped:
            msg = f'{skipped} references skipped: the clock ran more than {STEP_DEPTH} samples on'
            return WARN, msg, vals
        return OK, f'publishing {self.profile.kind.value}', vals

    def summary(self) -> dict[str, object]:
        return {'samples': self.next_k, 'tracking': self._result}


def main() -> int:
    """Entry point ``reference``."""
    return node_main(ReferenceNode, 'reference')


if __name__ == '__main__':
    raise SystemExit(main())
