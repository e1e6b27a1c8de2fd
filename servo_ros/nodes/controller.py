"""Controller node: the core Controller answering each table state with a drive command.

State k (``/turntable/joint_states``) is answered once the reference with the same stamp is
there (``/reference``, usually already received): ``Controller.step(theta - theta_ref,
omega - omega_ref)``, exactly as ``simulate`` calls it, so a lockstep run reproduces
``simulate`` bit for bit.  The command and the controller's internal signals go out stamped
with the state's stamp.  Runtime parameter changes are validated as a whole by building a
new LoopParams (a bad request changes nothing) and applied bumplessly
(``Controller.reconfigure``).  Without states for ``stale_timeout`` (wall) the controller
holds: no integration, no command (the plant's watchdog drives 0), WARN; a state whose
reference does not come within ``stale_timeout`` is not answered, ERROR.  Both level
changes go out on ``/diagnostics`` at once (at most every ``DIAG_MIN_PERIOD``), not only at
the next periodic report.

Every state and reference is validated before it is used (:func:`input_fault`): exactly one
joint ``'table'`` with one position, velocity and effort; every value finite; ``|theta| <=``
:data:`MAX_ANGLE` and ``|omega| <=`` :data:`MAX_RATE`; and a stamp not older than the newest
answered state (a state already answered or older, a reference for a sample already passed:
``past``).  A rejected message is counted as ``rejected.<reason>`` (``malformed``,
``non_finite``, ``out_of_range``, ``past``), never integrated, never refreshes the stale
watch and never replaces a held reference; the node reports WARN naming the last rejection
for :data:`REJECT_WARN` after it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence

import rclpy
from sensor_msgs.msg import JointState

from servo_ros.cdr import JointStateWire
from servo_ros.core.config import loop_params
from servo_ros.core.controller import Controller
from servo_ros.core.schema import Value
from servo_ros.core.signals import controller_state_names
from servo_ros.interface import COMMAND, CONTROLLER_STATE, JOINT_STATES, NS_PER_S, REFERENCE
from servo_ros.ros.bus import LocalBus
from servo_ros.ros.node import (
    DIAG_MIN_PERIOD,
    DIAG_PERIOD,
    ERROR,
    OK,
    WARN,
    ServoNode,
    node_main,
)
from servo_ros.ros.qos import NEWEST_QOS, REFERENCE_QOS, STEP_DEPTH, STEP_QOS
from servo_ros.ros.spinning import GRACE

__all__ = [
    'MAX_ANGLE',
    'MAX_RATE',
    'MAX_REFS',
    'REJECT_REASONS',
    'REJECT_WARN',
    'ControllerNode',
    'input_fault',
    'main',
    'state_names',
]

READY_POLL = 0.02
"""Before the first state, readiness is re-checked this often [s] (wall)."""
MATCH_WAIT = 5.0
"""Longest wall time [s] the controller holds the states that arrive before its command and
state publishers are matched with every reader of the run (a controller restarted into a
running loop: the plant discovers it first, the recorder and monitor a little later, and
what goes out on a volatile topic before a reader is matched is lost for that reader).
After it the held states are answered anyway (``answered_unmatched``)."""

MAX_REFS = 2 * STEP_DEPTH
"""References held for future states before the older ones are pruned.  The reference node
publishes ahead (``reference.AHEAD`` samples), so the references of the next states are
normally all there; only references of states that never come (real time skips stale
states) have to be dropped, and that is done in one pass when this many are held."""
MAX_ANGLE = 1e9
"""Largest sane table or reference angle [rad] (1.6e8 turns; the angle is not wrapped).
Two reasons: float64 spacing at 1e9 is 1.2e-7 rad = 0.025 arcsec, 1/40 of the arc-second
accuracy this servo is built for (Wang 1979), so a larger angle has lost the resolution the
error ``theta - theta_ref`` needs; and it is nearly 10x the largest angle a valid
configuration reaches (a 100 rad/s ramp over the longest run, 1e6 s, plus the largest
offset: 1e8 rad)."""
MAX_RATE = 1e5
"""Largest sane table or reference rate [rad/s] (~1e6 rpm).  A solid rotor bursts once its
rim speed ``r |omega|`` passes ``sqrt(sigma / rho)`` (~2 km/s even for carbon fibre): at
1e5 rad/s that is already a table of 2 cm radius.  The fastest valid reference (a 10 rad
sine at 1 kHz, the schema's limits) needs 6.3e4 rad/s."""
REJECT_REASONS = ('malformed', 'non_finite', 'out_of_range', 'past')
"""Why a state or reference is rejected (counter ``rejected.<reason>``)."""
REJECT_WARN = 2 * DIAG_PERIOD
"""After a rejected input the node reports WARN for this long [s] (wall): at least one
periodic ``/diagnostics`` report names it."""


def input_fault(
    names: Sequence[str], pos: Sequence[float], vel: Sequence[float], eff: Sequence[float]
) -> str:
    """Why a decoded table state or reference must not be used (``''``: it may).

    Parameters
    ----------
    names : sequence of str
        ``name[]``: exactly one, ``'table'``.
    pos, vel, eff : sequence of float
        ``position[]`` [rad], ``velocity[]`` [rad/s], ``effort[]`` (state: applied drive
        [V]; reference: acceleration [rad/s^2]): one value each.

    Returns
    -------
    str
        ``'malformed'`` (joint names or array lengths), ``'non_finite'`` (a NaN or Inf),
        ``'out_of_range'`` (``|position| > MAX_ANGLE`` or ``|velocity| > MAX_RATE``) or
        ``''``.  The stamp (``past``) is the caller's to check.
    """
    if len(names) != 1 or names[0] != 'table':
        return 'malformed'
    if len(pos) != 1 or len(vel) != 1 or len(eff) != 1:
        return 'malformed'
    p, v = pos[0], vel[0]
    if not (math.isfinite(p) and math.isfinite(v) and math.isfinite(eff[0])):
        return 'non_finite'
    if abs(p) > MAX_ANGLE or abs(v) > MAX_RATE:
        return 'out_of_range'
    return ''


def state_names(n_lead: int) -> list[str]:
    """Names of the ``/controller/state`` entries (values in ``position[]``, bools as 0/1)."""
    return list(controller_state_names(n_lead))


class ControllerNode(ServoNode):
    """The controller node (see the module docstring)."""

    def __init__(
        self,
        *,
        context: rclpy.Context | None = None,
        cli_args: list[str] | None = None,
        bus: LocalBus | None = None,
    ) -> None:
        super().__init__('controller', context=context, cli_args=cli_args, bus=bus)
        self.ctl = Controller(loop_params(self.values))
        self.refs: dict[int, tuple[float, float]] = {}
        self.pending: dict[int, tuple[float, float, float]] = {}
        self.held: dict[int, tuple[float, float, float]] = {}  # until the outputs match
        self.outputs_matched = False
        self.last_stamp = -1
        self.first_stamp = -1
        self.run_over = False
        """The newest answered state was the run's last (``duration``): silence after it is
        the end of the run, not a stale plant (no WARN; see :meth:`last_state_answered`)."""
        self.t_state = 0.0
        self.stale = False
        self._grace = False
        self.no_ref = ''
        self.t_rejected = -math.inf
        self.last_rejected: tuple[str, str, int] = ('', '', -1)  # what, why, stamp [ns]
        self._report_at = 0.0  # a level change waits for the rate limit until then
        self._cmd = JointStateWire(['table'], 0, 0, 1).encode  # raw CDR (servo_ros.cdr)
        wire = JointStateWire(['table'], 1, 1, 1)  # states and references
        self._decode = wire.decode
        self._wire_names = wire.names  # what decode returns for a payload of this layout
        self._set_state_layout()
        self._why_not_ready = ''
        self.cmd_pub, self._send_cmd = self.sample_publisher(JointState, COMMAND, STEP_QOS)
        self.state_pub, self._send_state = self.sample_publisher(
            JointState, CONTROLLER_STATE, STEP_QOS
        )
        ref_sub = self.sample_subscription(JointState, REFERENCE, self._on_ref, REFERENCE_QOS)
        rt = self.values['mode'] == 'realtime'
        qos = NEWEST_QOS if rt else STEP_QOS
        state_sub = self.sample_subscription(JointState, JOINT_STATES, self._on_state, qos)
        self._inputs = [(state_sub, JOINT_STATES), (ref_sub, REFERENCE)]
        self.deadline = time.perf_counter()  # ready once the publishers are matched

    # -- parameters ------------------------------------------------------------------------
    def check(self, values: Mapping[str, Value]) -> None:
        loop_params(values)  # raises ConfigError naming the parameter

    def _set_state_layout(self) -> None:
        names = state_names(self.ctl.params.derivative.n_states)
        self._st = JointStateWire(names, len(names), 0, 0)

    def apply(self, changed: Sequence[str]) -> None:
        self.ctl.reconfigure(loop_params(self.values))
        self._set_state_layout()  # the lead stages may have changed
        self.get_logger().info('reconfigured (bumpless): ' + ', '.join(changed))

    @property
    def stale_timeout(self) -> float:
        """Stale-state timeout [s] (wall)."""
        return float(self.values['stale_timeout'])  # type: ignore[arg-type]

    def last_state_answered(self) -> bool:
        """Whether the newest answered state is the run's last one.

        The run has ``round(duration / h)`` states from the first one's stamp; in lockstep
        every one is answered.  In real time the controller answers the newest state only and
        may not see the first or the last: a last answered state within ``stale_timeout`` of
        the end counts (the stale watch fires only after that long without a state).
        """
        h = float(self.values['sample_period'])  # type: ignore[arg-type]
        n = round(float(self.values['duration']) / h)  # type: ignore[arg-type]
        h_ns = round(h * NS_PER_S)
        if n <= 0 or self.first_stamp < 0 or h_ns <= 0:
            return False
        end = self.first_stamp + (n - 1) * h_ns
        late = round(self.stale_timeout * NS_PER_S) if self.values['mode'] == 'realtime' else 0
        return self.last_stamp >= end - late

    # -- samples ---------------------------------------------------------------------------
    def _reject(self, what: str, why: str, stamp: int) -> None:
        """Count a rejected input (``rejected.<why>``) and remember it for the report."""
        self.count('rejected.' + why)
        self.t_rejected = time.perf_counter()
        self.last_rejected = (what, why, stamp)  # formatted by health(), not per message

    def _sample(self, what: str, data: bytes) -> tuple[int, float, float] | None:
        """A state or reference: ``(stamp, position, velocity)``, or None once refused.

        The loop's own layout (one value each) passes one combined test, :func:`input_fault`'s
        accept; anything else goes through it for the reason it is refused, and a stamp not
        newer than the last answered is ``past``.
        """
        try:
            stamp, names, pos, vel, eff = self._decode(data)
        except (ValueError, IndexError):
            self._reject(what, 'malformed', -1)
            return None
        if (
            names is self._wire_names
            and abs(pos[0]) <= MAX_ANGLE
            and abs(vel[0]) <= MAX_RATE
            and math.isfinite(eff[0])
            and stamp > self.last_stamp
        ):
            return stamp, pos[0], vel[0]
        why = input_fault(names, pos, vel, eff)
        if not why and stamp <= self.last_stamp:
            why = 'past'  # its sample was answered already (or skipped)
        if why:
            self._reject(what, why, stamp)  # no integration, no stale-watch refresh
            return None
        return stamp, pos[0], vel[0]

    def _on_ref(self, data: bytes) -> None:
        got = self._sample('reference', data)
        if got is None:
            return
        stamp, pos, vel = got
        ref = (pos, vel)
        counters = self.counters
        counters['references'] = counters.get('references', 0) + 1
        st = self.pending.pop(stamp, None)
        if st is None:
            self.refs[stamp] = ref
        else:
            self._answer(stamp, st[0], st[1], ref)

    def _on_state(self, data: bytes) -> None:
        got = self._sample('state', data)
        if got is None:
            return
        stamp, theta, omega = got
        counters = self.counters
        counters['states'] = counters.get('states', 0) + 1
        now = time.perf_counter()
        if self.stale:
            self.stale = False
            self.count('stale_recoveries')
        self.t_state = now
        self.deadline = now + self.stale_timeout
        if not self.outputs_matched:  # e.g. restarted into a running loop: hold (MATCH_WAIT)
            self.held[stamp] = (theta, omega, now)
            self.deadline = now
            return
        self._take(stamp, theta, omega, now)

    def _take(self, stamp: int, theta: float, omega: float, now: float) -> None:
        ref = self.refs.pop(stamp, None)
        if ref is None:
            self.pending[stamp] = (theta, omega, now)
        else:
            self._answer(stamp, theta, omega, ref)

    def _release_held(self, now: float) -> bool:
        """Answer the held states once the outputs are matched (or after MATCH_WAIT).

        Whether the states are still held (the caller polls again later).
        """
        why = self.unmatched([(self.cmd_pub, COMMAND), (self.state_pub, CONTROLLER_STATE)])
        if why and now - min(v[2] for v in self.held.values()) < MATCH_WAIT:
            self.deadline = now + READY_POLL
            return True
        if why:
            self.count('answered_unmatched')
            self.get_logger().warning(
                f'answering although not matched after {MATCH_WAIT:g} s: {why}'
            )
        self.outputs_matched = True
        held, self.held = self.held, {}
        for k in sorted(held):
            self._take(k, *held[k])
        return False

    def _answer(self, stamp: int, theta: float, omega: float, ref: tuple[float, float]) -> None:
        delta = theta - ref[0]
        rate = omega - ref[1]
        drive, u_amp, u1, u2, u_c, lead, amp_sat, clamped = self.ctl.step_values(delta, rate)
        self.last_stamp = stamp
        if self.first_stamp < 0:
            self.first_stamp = stamp
        self._send_cmd(self._cmd(stamp, (), (), (drive,)))
        row = (u_amp, u1, u2, u_c, *lead, float(amp_sat), float(clamped), delta, rate, drive)
        self._send_state(self._st.encode(stamp, row))
        counters = self.counters
        counters['commands'] = counters.get('commands', 0) + 1
        if self.pending or len(self.refs) > MAX_REFS:
            self._prune(stamp)

    def _prune(self, stamp: int) -> None:
        """Forget states and references older than the state just answered."""
        self.refs = {k: v for k, v in self.refs.items() if k > stamp}
        self.pending = {k: v for k, v in self.pending.items() if k > stamp}
        self.no_ref = ''

    def poll(self, now: float) -> None:
        if self.count_of('states') == 0:
            # volatile topics: what is published before a reader is matched is lost
            outputs = self.unmatched([(self.cmd_pub, COMMAND), (self.state_pub, CONTROLLER_STATE)])
            # ready (for the start) also needs the inputs heard: a plant that already sees
            # this reader would send states it cannot receive yet; the outputs alone decide
            # whether states are held (a restart into a running loop: they do arrive)
            why = outputs or self.unheard(self._inputs)
            ready = not why
            if why and why != self._why_not_ready:
                self.get_logger().debug(f'not ready: {why}')
            self._why_not_ready = why
            if ready != self.ready:
                self.ready = ready
                self.publish_diagnostics(now, force=True)
            self.outputs_matched = not outputs
            self.deadline = now + READY_POLL
            return
        if self.held and self._release_held(now):
            return
        if not self.ready:
            self.ready = True  # states flow (a loop started without a launcher)
        stale = bool(self.t_state) and not self.stale and now - self.t_state > self.stale_timeout
        old = [k for k, v in self.pending.items() if now - v[2] > self.stale_timeout]
        if (stale or (old and not self.no_ref)) and not self._grace:
            self._grace = True  # first handle what arrived while this process was not running
            self.deadline = now + GRACE
            return
        self._grace = False
        self.deadline = now + 0.5 * self.stale_timeout
        changed = False
        if stale and self.last_state_answered():
            stale = False
            if not self.run_over:
                self.run_over = True
                changed = True
            self.deadline = math.inf  # nothing to watch until a next state (a new run)
        if stale:
            self.stale = True
            self.count('stale_events')
            changed = True
        if old and not self.no_ref:
            self.count('unanswered_no_reference')
            self.no_ref = f'no reference for the state at t = {min(old) / 1e9:.6f} s'
            changed = True
        if self.stale and not self.pending:
            self.deadline = math.inf  # nothing to watch until the next state
        if changed or (self._report_at and now >= self._report_at):
            self._report(now)
        elif self._report_at:
            self.deadline = min(self.deadline, self._report_at)

    def _report(self, now: float) -> None:
        """Publish a level change at once, at most every ``DIAG_MIN_PERIOD``.

        The spin loop publishes only the periodic report (every ``DIAG_PERIOD``); a change
        found by :meth:`poll` (stale, no reference) would otherwise wait up to that long.
        Within ``DIAG_MIN_PERIOD`` of the last report it goes out when that has passed.
        """
        due = self._diag_last + DIAG_MIN_PERIOD
        if now >= due:
            self._report_at = 0.0
            self.publish_diagnostics(now, force=True)
        else:
            self._report_at = due
            self.deadline = min(self.deadline, due)

    def health(self) -> tuple[int, str, dict[str, object]]:
        vals: dict[str, object] = {
            'last_stamp_s': self.last_stamp / 1e9,
            'u_c': self.ctl.u_c,
            'pending_states': len(self.pending),
        }
        if self.no_ref:
            return ERROR, self.no_ref + ': holding (no command)', vals
        rejected = ''
        if time.perf_counter() - self.t_rejected < REJECT_WARN:
            what, why, stamp = self.last_rejected
            at = f' at t = {stamp / 1e9:.6f} s' if stamp >= 0 else ''
            rejected = f'rejected {self.rejections()} input(s), last: {what}{at} ({why})'
        if self.run_over:
            msg = f'run over: answered the last state (t = {self.last_stamp / 1e9:.6f} s)'
            return OK, msg + ('; ' + rejected if rejected else ''), vals
        if self.stale:
            msg = f'stale: no state for {self.stale_timeout:g} s; holding (no integration)'
            return WARN, msg + ('; ' + rejected if rejected else ''), vals
        if rejected:
            return WARN, rejected, vals
        return OK, 'running' if self.last_stamp >= 0 else 'waiting for states', vals

    def rejections(self) -> int:
        """Rejected states and references so far (all of :data:`REJECT_REASONS`)."""
        return sum(self.count_of('rejected.' + r) for r in REJECT_REASONS)

    def summary(self) -> dict[str, object]:
        return {'last_stamp_s': self.last_stamp / 1e9, 'u_c': self.ctl.u_c}


def main() -> int:
    """Entry point ``controller``."""
    return node_main(ControllerNode, 'controller')


if __name__ == '__main__':
    raise SystemExit(main())
