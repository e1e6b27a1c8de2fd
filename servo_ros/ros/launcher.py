"""Start, supervise and stop a servo_ros loop: the engine behind ``servo-ros run``.

A run gets its own ROS domain (a lock file per domain id under the temp directory, so that
concurrent runs on this machine never share one, and no DDS port of the domain bound by any
other process: :func:`servo_ros.ros.domain.choose_domain`) and localhost discovery unless
``ROS_AUTOMATIC_DISCOVERY_RANGE`` says otherwise.  Every node is its own process (or all of
them in one container process), each in its own process group, started as
``python -m servo_ros.nodes.<name> --ros-args --params-file <run dir>/params.yaml``.
The launcher waits until every node reports ``ready`` on ``/diagnostics`` (and stays ready
for :data:`READY_SETTLE`), then calls ``/plant/start`` (std_srvs/Trigger), which succeeds only
once the plant's own publishers and subscription are matched.  The nodes learn the run's
node list from ``SERVO_ROS_NODES`` (each waits for its readers among them) and, one process
per node, their CPUs from ``SERVO_ROS_CPUS`` (:func:`cpu_layout`).  Shutdown: SIGINT to
every process group, SIGTERM after a grace period, SIGKILL after another; children also get
SIGTERM if the launcher dies (PDEATHSIG).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import yaml

from servo_ros.core.config import Scenario, load_scenario
from servo_ros.errors import ConfigError, TransportError
from servo_ros.interface import PLANT_START, STOPPED_LAST, status_node
from servo_ros.ros.dds_profile import profile_env, profile_xml_for
from servo_ros.ros.domain import choose_domain
from servo_ros.ros.run_options import RunOptions, cpu_layout, recorder_available
from servo_ros.ros.spawn import group_alive, spawn

if TYPE_CHECKING:
    from servo_ros.ros.spinning import StopFlag

__all__ = ['LoopRun', 'NodeStatus']

READY_SETTLE = 0.3
"""Every node must stay ready this long [s] before the plant is started."""


@dataclass
class NodeStatus:
    """The latest ``/diagnostics`` status of one node."""

    level: int = 3
    message: str = ''
    values: dict[str, str] = field(default_factory=dict)
    worst: int = 0
    seen: float = 0.0


class LoopRun:
    """One run of the loop (a context manager: leaving it always stops every process).

    Parameters
    ----------
    opts : RunOptions
        What to run.
    on_status : callable, optional
        Called with ``(node, NodeStatus)`` for every diagnostics status received.
    """

    def __init__(
        self,
        opts: RunOptions,
        *,
        on_status: Callable[[str, NodeStatus], None] | None = None,
        stop: StopFlag | None = None,
    ) -> None:
        self.opts = opts
        self.stop_flag = stop
        self.scenario: Scenario = load_scenario(
            opts.scenario,
            extra_files=opts.extra_files,
            duration=opts.duration,
            namespace=opts.namespace,
        )
        if opts.bag is not None and not recorder_available():
            msg = '--bag: the recorder node (servo_ros.nodes.recorder) is not available'
            raise ConfigError(msg)
        self.lockstep = not opts.realtime
        self.run_dir = opts.run_dir or Path(tempfile.mkdtemp(prefix='servo_ros_run_'))
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.params_file = self.run_dir / 'params.yaml'
        self.on_status = on_status
        self.status: dict[str, NodeStatus] = {}
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.exit_codes: dict[str, int | None] = {}
        self.domain_id = -1
        self.domain_reason = ''
        self._lock: IO[str] | None = None
        self._ctx: Any = None
        self._node: Any = None
        self._exec: Any = None
        self.t_started = math.nan
        self._finished = False
        self._steps_seen: tuple[str | None, float] = (None, time.monotonic())
        """The plant's newest reported step count and when [s] (monotonic) it changed."""
        self._signalled: set[str] = set()
        self.node_names = list(opts.nodes) + (['recorder'] if opts.bag is not None else [])
        if opts.foxglove is not None:
            self.node_names.append('bridge')
        pin = opts.pin_cpus and not opts.composed
        self.cpus = cpu_layout(self.node_names, sorted(os.sched_getaffinity(0))) if pin else {}

    # -- set-up ----------------------------------------------------------------------------
    def _write_params(self) -> None:
        mode = 'lockstep' if self.lockstep else 'realtime'
        doc: dict[str, Any] = {}
        for node, vals in self.scenario.values.items():
            out: dict[str, Any] = {}
            for k, v in vals.items():
                if k == 'mode':
                    v = mode
                elif k == 'duration':
                    v = float(self.scenario.duration)
                elif k == 'bag_path' and self.opts.bag is not None:
                    v = str(self.opts.bag)
                elif k == 'foxglove_port' and self.opts.foxglove is not None:
                    v = self.opts.foxglove
                if isinstance(v, tuple) and not v:
                    continue  # an empty array has no type in a ROS parameter file
                out[k] = list(v) if isinstance(v, tuple) else v
            doc[f'/**/{node}'] = {'ros__parameters': out}  # in any namespace
        self.params_file.write_text(yaml.safe_dump(doc, sort_keys=True))

    def env(self) -> dict[str, str]:
        """Environment of the node processes."""
        env = dict(os.environ)
        env['ROS_DOMAIN_ID'] = str(self.domain_id)
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        env['SERVO_ROS_RUN_DIR'] = str(self.run_dir)
        env['SERVO_ROS_START'] = 'trigger'
        env['SERVO_ROS_NODES'] = ','.join(self.node_names)
        env['PYTHONUNBUFFERED'] = '1'
        env.update(profile_env(env, self.run_dir / 'fastdds.xml'))  # unless the user has one
        if self.opts.executor:
            env['SERVO_ROS_EXECUTOR'] = self.opts.executor
        if self.opts.rt_priority is not None:
            env['SERVO_ROS_RT_PRIORITY'] = str(self.opts.rt_priority)
        return env

    def ros_args(self, name: str) -> list[str]:
        """ROS arguments of process ``name``.

        In lockstep every node but the plant runs on sim time; the plant owns ``/clock``
        and does not subscribe to its own clock.
        """
        out = ['--ros-args', '--params-file', str(self.params_file)]
        if self.opts.namespace != '/':
            out += ['-r', f'__ns:={self.opts.namespace}']
        if self.lockstep and name not in ('plant', 'container'):
            out += ['-p', 'use_sim_time:=true']
        return out

    def spawn(self, name: str) -> subprocess.Popen[bytes]:
        """Start process ``name`` (a node, or ``container``) in its own process group."""
        if name == 'container':
            nodes = ','.join(n for n in self.node_names)
            cmd = [sys.executable, '-m', 'servo_ros.ros.container', '--nodes', nodes]
            if self.lockstep:
                cmd.append('--sim-time')
        else:
            cmd = [sys.executable, '-m', f'servo_ros.nodes.{name}']
        env = self.env()
        if self.cpus.get(name):  # applied by the node itself, once it is set up
            env['SERVO_ROS_CPUS'] = ','.join(str(c) for c in self.cpus[name])
        log = (self.run_dir / f'{name}.log').open('ab')
        p = spawn([*cmd, *self.ros_args(name)], env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        self.procs[name] = p
        self.exit_codes.pop(name, None)
        self._signalled.discard(name)
        return p

    def __enter__(self) -> LoopRun:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Allocate the domain, start the probe node and every node process."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from servo_ros.interface import DIAGNOSTICS
        from servo_ros.ros.qos import DIAG_QOS

        choice = choose_domain(self.opts.domain_id)
        self.domain_id, self._lock, self.domain_reason = (
            choice.domain_id,
            choice.lock,
            choice.reason,
        )
        for old in ('*.json', '*.npz', '*.log'):  # a reused run dir: nothing stale counts
            for f in self.run_dir.glob(old):
                f.unlink()
        self._write_params()
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        (self.run_dir / 'fastdds.xml').write_text(profile_xml_for(os.environ))
        self._ctx = rclpy.Context()
        rclpy.init(
            context=self._ctx,
            domain_id=self.domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        self._node = rclpy.create_node(
            'servo_ros_launcher', namespace=self.opts.namespace, context=self._ctx
        )
        self._node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag, DIAG_QOS)
        self._exec = SingleThreadedExecutor(context=self._ctx)
        self._exec.add_node(self._node)
        if self.opts.composed:
            self.spawn('container')
        else:
            for n in self.node_names:
                self.spawn(n)

    def _on_diag(self, msg: Any) -> None:
        now = time.monotonic()
        for st in msg.status:
            name = status_node(st.name, self.opts.namespace)
            if not name:
                continue  # another loop's node, or not a node's own status
            s = self.status.setdefault(name, NodeStatus())
            s.level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            s.message = st.message
            s.values = {kv.key: kv.value for kv in st.values}
            s.seen = now
            if not math.isnan(self.t_started) and not self.finished:  # during the run
                s.worst = max(s.worst, s.level)
            if self.on_status is not None:
                self.on_status(name, s)

    # -- supervision -----------------------------------------------------------------------
    def spin(self, seconds: float) -> None:
        """Handle launcher-side ROS traffic for ``seconds`` and check the processes.

        Raises
        ------
        KeyboardInterrupt
            When the stop flag (``stop=``) is set: Ctrl-C is noted by the signal handler and
            acted on here, between two waits.  A ``KeyboardInterrupt`` raised by the handler
            itself can land in a finalizer, where Python drops it: the launcher then ran on.
        """
        t_end = time.monotonic() + seconds
        while True:
            if self.stop_flag is not None and self.stop_flag.is_set:
                raise KeyboardInterrupt
            self._exec.spin_once(timeout_sec=max(0.0, min(0.05, t_end - time.monotonic())))
            self.check_processes()
            if time.monotonic() >= t_end:
                return

    def check_processes(self) -> None:
        """Record exits; a node that dies before the plant finished is an error."""
        for name, p in self.procs.items():
            rc = p.poll()
            if rc is None or name in self.exit_codes:
                continue
            self.exit_codes[name] = rc
            if rc != 0 and not self.finished:
                tail = self.log_tail(name)
                msg = f'node {name} exited with status {rc} before the run finished: {tail}'
                raise TransportError(msg)

    def log_tail(self, name: str, lines: int = 3) -> str:
        """Last lines of a process log (the container's for any node when composed)."""
        if self.opts.composed and name in self.node_names:
            name = 'container'
        try:
            text = (self.run_dir / f'{name}.log').read_text(errors='replace').strip()
        except OSError:
            return ''
        return ' | '.join(text.splitlines()[-lines:])

    @property
    def finished(self) -> bool:
        """The plant reported (diagnostics or summary file) that it ran all its steps."""
        if not self._finished:
            st = self.status.get('plant')
            if st is not None and st.values.get('finished') == 'true':
                self._finished = True
            else:
                f = self.run_dir / 'plant.json'
                with contextlib.suppress(OSError, ValueError):
                    self._finished = f.is_file() and json.loads(f.read_text()).get('finished')
        return bool(self._finished)

    def ready(self) -> list[str]:
        """Nodes not ready yet (empty when all are)."""
        out = []
        names = set(self._node.get_node_names())
        for n in self.node_names:
            st = self.status.get(n)
            if n not in names or st is None or st.values.get('ready') != 'true':
                out.append(n)
        return out

    def wait_ready(self) -> None:
        """Wait until every node is ready, then start the plant (TransportError on timeout)."""
        from std_srvs.srv import Trigger

        t_end = time.monotonic() + self.opts.startup_timeout
        while True:
            while self.ready():
                if time.monotonic() > t_end:
                    msg = f'nodes not ready after {self.opts.startup_timeout:g} s: {self.ready()}'
                    raise TransportError(msg)
                self.spin(0.05)
            # A node re-checks its matching until the run starts: one that just discovered a
            # new reader reports not ready again.  Start only once all stayed ready a while.
            self.spin(READY_SETTLE)
            if not self.ready():
                break
        cli = self._node.create_client(Trigger, PLANT_START)
        why = f'service {cli.srv_name} not available'
        refused = ''  # the reason of the latest refusal: what the timeout reports
        pending: list[Any] = []  # calls not answered yet: a late answer counts too
        t_call = -math.inf
        while time.monotonic() < t_end:
            now = time.monotonic()
            if cli.service_is_ready() and (not pending or now - t_call > 2.0):
                pending.append(cli.call_async(Trigger.Request()))  # again after 2 s: a
                t_call = now  # request or answer can be lost while the service matches
                why = f'no answer from /{PLANT_START}'
            for fut in [f for f in pending if f.done()]:
                pending.remove(fut)
                res = fut.result()
                if res is not None and res.success:
                    self.t_started = time.monotonic()
                    self._steps_seen = (None, self.t_started)
                    return
                refused = res.message if res is not None else refused
                t_call = -math.inf  # refused (not matched yet): ask again soon
            self.spin(0.01 if pending else 0.05)
        msg = f'the plant did not start within {self.opts.startup_timeout:g} s: {refused or why}'
        raise TransportError(msg)

    def wait_done(self, timeout: float | None = None) -> bool:
        """Wait until the plant finished (True) or ``timeout`` [s] passed (False).

        Raises
        ------
        TransportError
            The plant process ended before finishing, a node died, or the plant reported no
            new step for ``stall_timeout`` [s] (:meth:`_stalled`).
        """
        t_end = math.inf if timeout is None else time.monotonic() + timeout
        while not self.finished:
            p = self.procs.get('plant') or self.procs.get('container')
            if p is not None and p.poll() is not None:
                self.check_processes()  # raises if it failed
                if not self.finished:
                    msg = f'the plant process ended before finishing: {self.log_tail("plant")}'
                    raise TransportError(msg)
            now = time.monotonic()
            st = self.status.get('plant')
            steps = st.values.get('steps') if st is not None else None
            if steps != self._steps_seen[0]:
                self._steps_seen = (steps, now)
            elif now - self._steps_seen[1] > self.opts.stall_timeout:
                self._stalled(now - self._steps_seen[1], steps)
            if now > t_end:
                return False
            self.spin(0.05)
        # at once: the nodes must not see the end as a fault; the readers of the last samples
        # (recorder, bridge) last, once every other node has published (and flushed) them
        self.signal_others(exclude=STOPPED_LAST)
        t_rec = time.monotonic() + self.opts.grace
        while time.monotonic() < t_rec and any(
            p.poll() is None
            for n, p in self.procs.items()
            if n not in STOPPED_LAST and not self._self_ending(n)
        ):
            self.spin(0.02)
        self.signal_others()
        return True

    def _stalled(self, quiet: float, steps: str | None) -> None:
        """The plant made no progress: every node process prints its stacks to its log."""
        from servo_ros.ros.spinning import STACKS_SIGNAL

        for p in self.procs.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, STACKS_SIGNAL)
        self.spin(1.0)  # the dumps are written from a C handler: at once, unless stopped
        at = f'at step {steps}' if steps is not None else 'no plant diagnostics'
        msg = (
            f'the plant made no progress for {quiet:.0f} s ({at}): the stacks of every node '
            f'process are in {self.run_dir}/*.log; last plant lines: {self.log_tail("plant")}'
        )
        raise TransportError(msg)

    def _self_ending(self, name: str) -> bool:
        return name in ('plant', 'container') and self.finished

    def signal_others(self, sig: int = signal.SIGINT, *, exclude: tuple[str, ...] = ()) -> None:
        """Send ``sig`` to every process that does not end by itself (all but a finished plant)."""
        for n, p in self.procs.items():
            if n in exclude:
                continue
            if p.poll() is None and not self._self_ending(n) and n not in self._signalled:
                self._signalled.add(n)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, sig)

    def stop(self, names: list[str] | None = None, *, sig: int = signal.SIGINT) -> None:
        """Stop processes (all by default): ``sig``, then SIGTERM, then SIGKILL.

        A plant (or container) that finished its run exits by itself and is only signalled
        if it has not done so within the grace period.
        """
        targets = {n: p for n, p in self.procs.items() if names is None or n in names}
        steps = [(sig, self.opts.grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)]
        for i, (s, wait) in enumerate(steps):
            alive = {n: p for n, p in targets.items() if p.poll() is None}
            if not alive:
                break
            for n, p in alive.items():
                if i == 0 and (self._self_ending(n) or n in self._signalled):
                    continue  # ends by itself, or already asked (a second SIGINT is abrupt)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, s)
            t_end = time.monotonic() + wait
            while time.monotonic() < t_end and any(p.poll() is None for p in alive.values()):
                if self._exec is not None:
                    self._exec.spin_once(timeout_sec=0.02)
                else:
                    time.sleep(0.02)
        for n, p in targets.items():
            self.exit_codes[n] = p.wait()
            if group_alive(p.pid):  # anything the node left in its group
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)

    def kill(self, name: str) -> None:
        """SIGKILL one node process (a crash, for tests)."""
        p = self.procs[name]
        os.killpg(p.pid, signal.SIGKILL)
        self.exit_codes[name] = p.wait()

    def close(self) -> None:
        """Stop every process and release the ROS context and the domain id."""
        from servo_ros.ros.spinning import teardown_limit

        try:
            self.stop()
        finally:
            with teardown_limit():  # rcl_node_fini can hang with the GIL held (limit_teardown)
                if self._node is not None:
                    self._node.destroy_node()
                    self._node = None
                if self._ctx is not None:
                    with contextlib.suppress(Exception):
                        self._exec.shutdown(timeout_sec=0.5)
                    self._ctx.try_shutdown()
                    self._ctx = None
            if self._lock is not None:
                self._lock.close()
                self._lock = None

    @property
    def probe(self) -> Any:
        """The launcher's own rclpy node (for tests: parameter clients, subscriptions)."""
        return self._node

    def summaries(self) -> dict[str, Mapping[str, Any]]:
        """The node summaries written at shutdown (``<run dir>/<node>.json``)."""
        out: dict[str, Mapping[str, Any]] = {}
        for n in self.node_names:
            p = self.run_dir / f'{n}.json'
            if p.is_file():
                out[n] = json.loads(p.read_text())
        return out
