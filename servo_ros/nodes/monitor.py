"""Monitor node: Lyapunov function, its derivative and the certified region, live.

For every ``controller/state`` sample the monitor evaluates V, dV/dt along the model and
the measured dV/dt, and compares V with c* (the same core code as the offline analysis).
Alarms, input validation, gaps, QoS and batching: docs/internals.md (The monitor).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import qos_profile_parameter_events
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64

from servo_ros.cdr import JointStateWire
from servo_ros.core.certify import Certificate, PMethod, certify
from servo_ros.core.config import loop_params
from servo_ros.core.loop import analysis_state
from servo_ros.core.params import LoopParams
from servo_ros.core.rounding import dvdt_rounding_bound
from servo_ros.core.schema import specs_for
from servo_ros.core.signals import LYAPUNOV_NAMES as SIGNAL_NAMES
from servo_ros.core.signals import controller_state_names
from servo_ros.core.simulate import ARCSEC, SETTLE_BAND
from servo_ros.interface import CONTROLLER_STATE, LYAPUNOV, MONITOR_PROGRESS, NS_PER_S
from servo_ros.ros.bus import LocalBus
from servo_ros.ros.node import ERROR, OK, WARN, ServoNode, node_main
from servo_ros.ros.qos import LATCHED_QOS, STEP_QOS, state_qos

__all__ = [
    'DIVERGE',
    'LYAPUNOV_NAMES',
    'MAX_GAPS',
    'MAX_VALUE',
    'PROGRESS',
    'WARN_HOLD',
    'MonitorNode',
    'main',
]

PROGRESS = MONITOR_PROGRESS
"""Latched std_msgs/UInt64: stamp [ns] of the newest sample handled (plant flow control)."""

DIVERGE = 100.0
"""V above ``DIVERGE * max(V_first, c*)`` is reported as divergence (two decades: a heuristic
threshold, not a theorem; fast_start, stable in practice, peaks at 3.9 x V_first)."""

LYAPUNOV_NAMES = list(SIGNAL_NAMES)
MAX_VALUE = 1e100
"""Largest sum of ``|values|`` of a ``/controller/state`` sample taken as a measurement.

A sanity bound, far from both sides: a run stays below ~1e16 (the diverging conventional
scenario grows polynomially, ``|x| ~ 1e7`` after 40 s, ~1e16 extrapolated to the longest
run, ``duration <= 1e6`` s; the drive is clamped to ``MAX_COMMAND``), and V = x^T P x of
such values stays far from overflow (1e308).  The garbage injector's 1e300 is beyond it."""
WARN_HOLD = 1.0
"""A rejection or a gap keeps the monitor at WARN this long [s] (wall): at least one
periodic report (``DIAG_PERIOD`` = 0.5 s) carries it."""
MAX_GAPS = 100
"""Gaps listed in the summary (all of them are counted)."""
BATCH = 64
"""Samples evaluated together (vectorised); a partial batch waits at most FLUSH_AFTER."""
FLUSH_AFTER = 0.01
"""Longest wait of a buffered sample [s] (wall): the monitor stays live to 10 ms."""
BATCH_WAIT = 0.004
"""Off the critical path: arriving samples are handled in batches at most this old [s]."""
READY_POLL = 0.02
"""Before the first sample, readiness is re-checked this often [s] (wall)."""


class MonitorNode(ServoNode):
    """The monitor node (see the module docstring)."""

    def __init__(
        self,
        *,
        context: rclpy.Context | None = None,
        cli_args: list[str] | None = None,
        bus: LocalBus | None = None,
    ) -> None:
        super().__init__('monitor', context=context, cli_args=cli_args, bus=bus)
        t0 = time.perf_counter()
        self.cert = certify(*self._setup())
        self.get_logger().debug(
            f'certified region c* = {self.cert.c_star:.6g} ({self.values["lyapunov"]} P, '
            f'{self.values["region_directions"]} directions) in {time.perf_counter() - t0:.2f} s'
        )
        self._next: Certificate | None = None
        self.alarms: dict[str, dict[str, object]] = {}
        self.v_first: float | None = None
        self.stamp0: int | None = None
        self.v_max = -math.inf
        self.settled_at: float | None = None
        """Sim time [s] since which ``|delta|`` stayed within ``SETTLE_BAND`` (None: it is
        outside now): the live form of ``core.simulate.settle_time``."""
        self.delta_last = math.nan
        self.result = ''
        """The run's one-line verdict, once the run is over (:meth:`finish`)."""
        self.entered: float | None = None
        self.prev: tuple[int, float] | None = None
        self.sat_now = ''
        self._last_row: list[float] = []
        v = self.values
        self.h_ns = round(self.cert.params.sample_period * NS_PER_S)
        self.lockstep = v['mode'] == 'lockstep'
        dur = float(v['duration'])  # type: ignore[arg-type]
        self._span = max(1, round(dur / self.cert.params.sample_period)) * self.h_ns
        self._span = self._span if dur > 0.0 else 0  # stamps of the run: [first, first + span)
        self._end = -1  # newest valid stamp (-1: no limit); set with the first sample
        self.newest = -1  # stamp [ns] of the newest accepted sample
        self.gaps: list[tuple[float, int]] = []  # (t of the first missing sample [s], missing)
        self.n_gaps = 0
        self.last_gap: tuple[float, int] | None = None
        self._warn_at = -math.inf  # wall time of the last rejection or gap
        self._refused = ''  # why the last parameter event was refused
        self._logged: set[str] = set()
        self._idx: dict[str, int] = {}
        self._names: tuple[str, ...] = ()
        self._n_values = 0
        self._set_layout()  # also the fast decoder of that layout
        self._buf: list[tuple[int, Sequence[float]]] = []
        # raw CDR (see servo_ros.ros.qos); no frame_id, as the typed message this replaced
        self._out = JointStateWire(LYAPUNOV_NAMES, len(LYAPUNOV_NAMES), 0, 0, frame_id='').encode
        self.pub, self._send = self.sample_publisher(JointState, LYAPUNOV, STEP_QOS)
        self._progress = UInt64()
        self.progress_pub = self.create_publisher(UInt64, PROGRESS, LATCHED_QOS)
        ns = self.get_namespace().rstrip('/')
        self._controller = f'{ns}/controller'  # the loop's controller, in this namespace
        self.create_subscription(
            ParameterEvent, '/parameter_events', self._on_event, qos_profile_parameter_events
        )
        self._sub = self.sample_subscription(
            JointState, CONTROLLER_STATE, self._on_state, state_qos(str(v['state_reliability']))
        )
        self.deadline = time.perf_counter()  # ready once matched with the controller
        self.batch_wait = BATCH_WAIT

    def _setup(self) -> tuple[LoopParams, PMethod, int]:
        v = self.values
        return loop_params(v), PMethod(v['lyapunov']), int(v['region_directions'])  # type: ignore[arg-type]

    def _set_layout(self) -> None:
        """The ``/controller/state`` layout of the monitor's loop (the only one accepted)."""
        names = controller_state_names(self.cert.params.derivative.n_states)
        self._names = names
        self._n_values = len(names)
        self._idx = ix = {n: i for i, n in enumerate(names)}
        self._flags = (ix['amp_saturated'], ix['integral_clamped'], ix['drive'], ix['delta'])
        self._decode = JointStateWire(names, len(names), 0, 0).decode  # fast for that layout

    # -- parameters ------------------------------------------------------------------------
    def check(self, values: Any) -> None:
        loop_params(values)

    def apply(self, changed: Sequence[str]) -> None:
        if self._buf:
            self._flush()  # samples of the old loop go with the old certificate
        params, method, directions = self._setup()
        self.cert = certify(params, method, directions, region=False)  # V now, c* later
        self.prev = None
        self._set_layout()  # (lead_stages is read-only: the same layout)

        def work() -> None:
            self._next = certify(params, method, directions)

        threading.Thread(target=work, name='region', daemon=True).start()

    def _on_event(self, ev: ParameterEvent) -> None:
        """Follow the controller's changes of the monitor's parameters.

        Only the parameters that differ from the monitor's are set (at once, atomically).
        A change the monitor refuses -- rclpy's checks (type, descriptor range, read-only)
        or :meth:`check` (an invalid loop) -- or a value that is not set counts as
        ``rejected.parameter``, and the reason goes into the next report (WARN).
        """
        if ev.node != self._controller:
            return
        mine = {p.name for p in specs_for('monitor')}
        prm: list[Parameter] = []
        for p in (*ev.new_parameters, *ev.changed_parameters):
            if p.name not in mine:
                continue
            try:
                value = parameter_value_to_python(p.value)
            except Exception as exc:  # an unknown value type
                self._refuse(f'{p.name}: {type(exc).__name__}')
                return
            if value is None:  # NOT_SET would undeclare the parameter
                self._refuse(f'{p.name}: no value')
                return
            if self.values.get(p.name) != value:
                prm.append(Parameter(p.name, value=value))
        if not prm:
            return
        try:
            res = self.set_parameters_atomically(prm)
        except Exception as exc:  # rclpy's ParameterException family, bad values
            self._refuse(f'{type(exc).__name__}: {exc}')
            return
        if not res.successful:
            self._refuse(res.reason)

    def _refuse(self, reason: str) -> None:
        self._refused = reason.splitlines()[0] if reason else 'refused'
        self._reject('parameter')

    # -- samples ---------------------------------------------------------------------------
    def _alarm(self, key: str, t: float, text: str) -> None:
        a = self.alarms.get(key)
        if a is None:
            self.alarms[key] = {'first_t': t, 'count': 1, 'message': text}
            self.get_logger().error(text)
        else:
            a['count'] = int(a['count']) + 1  # type: ignore[call-overload]

    def _reject(self, why: str) -> None:
        """Count a refused input as ``rejected.<why>`` (logged once per reason)."""
        self.count('rejected.' + why)
        self._warn_at = time.perf_counter()
        if why not in self._logged:
            self._logged.add(why)
            self.get_logger().warning(f'rejected {why} input(s) (counted, reported)')

    def _on_state(self, data: bytes) -> None:
        """Validate one ``/controller/state`` sample and buffer it (see the module doc)."""
        try:
            stamp, names, pos, _, _ = self._decode(data)
        except ValueError:
            self._reject('malformed')
            return
        if names != self._names or len(pos) != self._n_values:
            self._reject('malformed')
            return
        total = sum(map(abs, pos))  # NaN and Inf propagate; one pass over the values
        if not total <= MAX_VALUE:
            self._reject('out_of_range' if all(map(math.isfinite, pos)) else 'non_finite')
            return
        newest = self.newest
        if stamp <= newest:
            self._reject('past')
            return
        if newest < 0:  # the first sample
            if self.lockstep:
                self.stamp0 = 0
                self._end = self._span - 1 if self._span else -1
                newest = -self.h_ns  # stamps start at 0: the ones before are missing
            else:
                self.stamp0 = stamp if stamp > 10**15 else 0  # real time: system-time stamps
                self._end = stamp + self._span - 1 if self._span else -1
                newest = stamp - self.h_ns  # no sample grid before the first one: no gap
        if stamp > self._end >= 0:
            self._reject('future')
            return
        if stamp - newest > self.h_ns:
            self._gap(newest, stamp)
        self.newest = stamp
        self.count('samples')
        self._buf.append((stamp, pos))
        if len(self._buf) >= BATCH:
            self._flush()
        elif len(self._buf) == 1:
            self.deadline = time.perf_counter() + FLUSH_AFTER

    def poll(self, now: float) -> None:
        self.deadline = math.inf
        if self.count_of('samples') == 0:
            # volatile topics: samples published before the match would be lost, both the
            # controller's to us and ours to our readers (re-checked until the first sample)
            # matched with every writer: ours, or what the graph shows when the run's
            # controller is not ours (SERVO_ROS_NODES without it: docs/nodes.md)
            fed = not self.unheard([(self._sub, CONTROLLER_STATE)])  # None: the bus
            ready = fed and not self.unmatched([(self.pub, LYAPUNOV)])
            if ready != self.ready:
                self.ready = ready
                self.publish_diagnostics(now, force=True)
            self.deadline = now + READY_POLL
        elif not self.ready:  # samples flow (a loop started without a launcher)
            self.ready = True
        if self._buf:
            self._flush()

    def _gap(self, before: int, after: int) -> None:
        """Stamps between ``before`` and ``after`` [ns] are missing: count and record them."""
        h = self.h_ns
        missing = (after - before + h // 2) // h - 1
        if missing < 1:
            return  # off the sample grid by less than half a step: no sample is missing
        self.count('missing_samples', missing)
        self.n_gaps += 1
        t = (before + h - (self.stamp0 or 0)) / 1e9
        self.last_gap = (t, missing)
        if len(self.gaps) < MAX_GAPS:
            self.gaps.append(self.last_gap)
        self._warn_at = time.perf_counter()
        if 'gap' not in self._logged:
            self._logged.add('gap')
            self.get_logger().warning(
                f'gap in {CONTROLLER_STATE}: {missing} sample(s) missing from t = {t:.6f} s '
                '(further gaps counted, reported)'
            )

    def _flush(self) -> None:
        """Evaluate the buffered samples at once (vectorised), then alarm and publish each."""
        if self._next is not None and self._next.params == self.cert.params:
            self.cert, self._next, self.prev = self._next, None, None
        buf, self._buf = self._buf, []
        ix, cert = self._idx, self.cert
        nl = cert.params.derivative.n_states
        X = np.vstack(
            [
                analysis_state(
                    cert.params,
                    delta=p[ix['delta']],
                    omega=p[ix['delta_rate']],
                    u_c=p[ix['u_c']],
                    lead=tuple(p[ix[f'q{i + 1}']] for i in range(nl)),
                )
                for _, p in buf
            ]
        )
        F = cert.model.field(X)
        V = cert.lyap.V(X)
        dV = cert.lyap.dVdt(X, lambda _x: F)
        tol = dvdt_rounding_bound(X, cert.abs_p, F)  # > 0 down to subnormal V
        for (stamp, p), v, dv, tl in zip(buf, V.tolist(), dV.tolist(), tol.tolist(), strict=True):
            self._sample(stamp, p, v, dv, tl)
        self._progress.data = max(buf[-1][0], 0)
        self.progress_pub.publish(self._progress)  # flow control: see plant.PROGRESS_TOPICS

    @property
    def last(self) -> dict[str, float]:
        """The newest published ``/monitor/lyapunov`` sample by name (empty before one)."""
        return dict(zip(LYAPUNOV_NAMES, self._last_row, strict=True)) if self._last_row else {}

    def _sample(self, stamp: int, p: Sequence[float], v: float, dv: float, tol: float) -> None:
        cert = self.cert
        i_amp, i_int, i_drive, i_delta = self._flags
        t = (stamp - (self.stamp0 or 0)) / 1e9
        dv_meas = math.nan
        if self.prev is not None and stamp - self.prev[0] == self.h_ns:  # not across a gap
            dv_meas = (v - self.prev[1]) / ((stamp - self.prev[0]) / 1e9)
        self.prev = (stamp, v)
        amp, integ = p[i_amp] > 0.5, p[i_int] > 0.5
        power = abs(p[i_drive]) > cert.params.plant.drive_limit
        if amp or integ or power:
            self.sat_now = ','.join(
                n for n, s in (('amplifier', amp), ('integral', integ), ('power', power)) if s
            )
            self.count('saturated_samples')
        else:
            self.sat_now = ''
        delta = p[i_delta]
        self.delta_last = delta
        if not abs(delta) <= SETTLE_BAND:  # (NaN too)
            self.settled_at = None
        elif self.settled_at is None:
            self.settled_at = t
        c = cert.c_star
        inside = v <= c
        if self.v_first is None:
            self.v_first = v
        self.v_max = max(self.v_max, v)
        if inside:
            if self.entered is None:
                self.entered = t
            if dv > tol:
                self._alarm(
                    'dvdt_positive_inside',
                    t,
                    f'dV/dt = {dv:.6g} > 0 inside the '
                    f'certified region (V = {v:.6g} <= c* = {c:.6g}) at t = {t:.4f} s',
                )
        elif self.entered is not None and v > c * (1.0 + self.leave_tolerance):
            self._alarm(
                'left_region',
                t,
                f'left the certified region at t = {t:.4f} s '
                f'(V = {v:.6g} > c* = {c:.6g}, entered at t = {self.entered:.4f} s)',
            )
        ref = max(self.v_first, c if math.isfinite(c) else 0.0)
        if ref > 0.0 and v > DIVERGE * ref:
            self._alarm(
                'diverging',
                t,
                f'diverging: V = {v:.6g} > {DIVERGE:g} x {ref:.6g} '
                f'(outside any certificate) at t = {t:.4f} s',
            )
        row = [
            v,
            dv,
            dv_meas,
            c,
            float(inside),
            float(bool(self.sat_now)),
            float(amp),
            float(integ),
            float(power),
            tol,
        ]
        self._last_row = row
        self._send(self._out(stamp, row))

    def finish(self) -> None:
        """Evaluate and publish the last, partial batch; log the run's verdict (one line)."""
        if self._buf:
            self._flush()
        if self.v_first is None:
            self.result = f'no /{CONTROLLER_STATE} sample received'
            self.get_logger().warning(self.result)
            return
        err = abs(self.delta_last) / ARCSEC
        band = f'{SETTLE_BAND / ARCSEC:g} arcsec'
        if self.settled_at is not None:
            head = f'converged: |theta - theta_ref| within {band} from t = {self.settled_at:.3f} s'
        else:
            head = f'not converged: |theta - theta_ref| = {err:.4g} arcsec at the end (> {band})'
        alarms = ', '.join(self.alarms) or 'none'
        self.result = (
            f'{head}; V {self.v_first:.4g} -> {self.last.get("V", math.nan):.4g} '
            f'(c* = {self.cert.c_star:.4g}); alarms: {alarms}'
        )
        log = self.get_logger()
        (log.info if self.settled_at is not None and not self.alarms else log.warning)(self.result)

    @property
    def leave_tolerance(self) -> float:
        """Relative V tolerance before leaving the region is an alarm [-]."""
        return float(self.values['leave_tolerance'])  # type: ignore[arg-type]

    def rejections(self) -> dict[str, int]:
        """``rejected.<reason>`` counters, without the prefix."""
        return {
            k.removeprefix('rejected.'): v
            for k, v in sorted(self.counters.items())
            if k.startswith('rejected.')
        }

    def input_warnings(self) -> list[str]:
        """What is wrong with the inputs (rejections, gaps), for the WARN message."""
        out = []
        rej = self.rejections()
        if rej:
            text = ', '.join(f'{k} {v}' for k, v in rej.items())
            out.append(f'rejected {sum(rej.values())} input(s) ({text})')
            if 'parameter' in rej:
                out.append(f'last refused /controller parameter event: {self._refused}')
        if self.last_gap is not None:
            t, n = self.last_gap
            out.append(
                f'{self.n_gaps} gap(s) in {CONTROLLER_STATE}, '
                f'{self.count_of("missing_samples")} sample(s) missing '
                f'(last at t = {t:.6f} s: {n} missing)'
            )
        return out

    def health(self) -> tuple[int, str, dict[str, object]]:
        vals: dict[str, object] = {
            'c_star': self.cert.c_star,
            **self.last,
            'max_V': self.v_max,
            'alarms': ','.join(self.alarms),
            'gaps': self.n_gaps,
        }
        if self.last_gap is not None:
            vals['last_gap_t'], vals['last_gap_missing'] = self.last_gap
        vals.update(self.verdict())
        if self.alarms:
            return ERROR, '; '.join(str(a['message']) for a in self.alarms.values()), vals
        warn = [f'saturated: {self.sat_now}'] if self.sat_now else []
        if time.perf_counter() - self._warn_at < WARN_HOLD:
            warn += self.input_warnings()
        if self.result:  # the run is over: its verdict first
            level = OK if self.settled_at is not None and not warn else WARN
            return level, '; '.join([self.result, *warn]), vals
        if warn:
            return WARN, '; '.join(warn), vals
        return OK, 'inside the certified region' if self.last.get('inside') else 'ok', vals

    def verdict(self) -> dict[str, object]:
        """``converged`` (settled into ``SETTLE_BAND`` up to the newest sample), the settle
        time [s] and the newest error [arcsec]."""
        return {
            'converged': self.settled_at is not None,
            'settle_time_s': self.settled_at if self.settled_at is not None else math.nan,
            'final_error_arcsec': abs(self.delta_last) / ARCSEC,
        }

    def summary(self) -> dict[str, object]:
        return {
            **self.verdict(),
            'result': self.result,
            'c_star': self.cert.c_star,
            'V_first': self.v_first,
            'max_V': self.v_max if self.v_first is not None else None,
            'V_last': self.last.get('V'),
            'entered_region_at_s': self.entered,
            'alarms': self.alarms,
            'gaps': [{'t': t, 'missing': n} for t, n in self.gaps],
            'gap_count': self.n_gaps,
            'input_warnings': self.input_warnings(),
        }


def main() -> int:
    """Entry point ``monitor``."""
    return node_main(MonitorNode, 'monitor')


if __name__ == '__main__':
    raise SystemExit(main())
