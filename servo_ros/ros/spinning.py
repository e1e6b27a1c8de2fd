"""The spin loop of the servo_ros nodes and the set-up of their processes.

One or several nodes on one executor (:func:`spin_nodes`), the drain at the end, and what a
node process does to itself before it spins: CPU pinning, real-time priority, a frozen heap.
Re-exported by :mod:`servo_ros.ros.node`.
"""

from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import gc
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from types import FrameType
from typing import TYPE_CHECKING, TextIO

import rclpy
from rclpy.exceptions import ROSInterruptException
from rclpy.executors import Executor, SingleThreadedExecutor

from servo_ros.errors import ConfigError

if TYPE_CHECKING:
    from servo_ros.ros.bus import LocalBus
    from servo_ros.ros.node import ServoNode

__all__ = [
    'DIAG_GUARD',
    'ENV_CPUS',
    'ENV_EXECUTOR',
    'ENV_RT_PRIORITY',
    'GRACE',
    'MAX_WAIT',
    'RT_NODES',
    'SIGNAL_ECHO',
    'SPIN_MARGIN',
    'STACKS_SIGNAL',
    'TEARDOWN_LIMIT',
    'StopFlag',
    'drain',
    'dump_stacks_on_signal',
    'flush_publishers',
    'freeze_heap',
    'limit_teardown',
    'make_executor',
    'pin_cpus',
    'process_usage',
    'realtime_priority',
    'spin_nodes',
    'teardown_limit',
]

ENV_EXECUTOR = 'SERVO_ROS_EXECUTOR'
ENV_RT_PRIORITY = 'SERVO_ROS_RT_PRIORITY'
ENV_CPUS = 'SERVO_ROS_CPUS'
RT_NODES = ('plant', 'controller', 'reference')
"""Nodes on the real-time path: they get ``SCHED_FIFO`` when asked for, the plant at the
given priority, the others one below, so that a step is never delayed by their work."""

MAX_WAIT = 0.05
"""Longest blocking wait of the spin loop [s] (signals are seen within this)."""
SPIN_MARGIN = 2e-4
"""A node deadline closer than this [s] is met by a busy wait, not by the executor's
timed wait (whose wake-up is too late by ~0.1 ms)."""

DIAG_GUARD = 5e-4
"""The periodic ``/diagnostics`` report waits while a node deadline is closer than this [s]."""

GRACE = 2 * SPIN_MARGIN
"""A timeout found expired is confirmed only after one more executor pass this long [s]:
what arrived while the process was not scheduled is handled first."""


SIGNAL_ECHO = 1.0
"""[s] a stop signal this soon after the first is its echo (Ctrl-C, then ros2 launch)."""

TEARDOWN_LIMIT = 4.0
"""[s] longest teardown of a node process once its work is done (executor, nodes, rclpy,
interpreter exit): well inside the 5 + 10 s after which ``ros2 launch`` sends SIGKILL."""


class StopFlag:
    """Set by SIGINT/SIGTERM (or by hand); the spin loop ends when it is set."""

    def __init__(self) -> None:
        self.is_set = False
        self.signum = 0
        self._first = 0.0

    def set(self, signum: int = 0) -> None:
        """Request the end of the spin loop."""
        self.is_set = True
        self.signum = signum

    def install(self) -> Callable[[], None]:
        """Catch SIGINT and SIGTERM; a second one exits at once, unless it is the echo.

        Ctrl-C in a terminal reaches every process of the foreground group, and ``ros2
        launch`` then sends its own SIGINT to each node: a repeat within
        :data:`SIGNAL_ECHO` of the first is the same request, not an abrupt stop.

        Returns a call that puts the previous handlers back (for a command that catches the
        signals only while it runs the loop in its own process).
        """
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def restore() -> None:
            for sig, h in old.items():
                signal.signal(sig, h if h is not None else signal.SIG_DFL)

        def handler(signum: int, frame: FrameType | None) -> None:
            now = time.monotonic()
            if self.is_set and now - self._first >= SIGNAL_ECHO:
                sys.exit(128 + signum)
            if not self.is_set:
                self._first = now
            self.set(signum)

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        return restore


STACKS_SIGNAL = signal.SIGUSR1
"""``kill -USR1 <pid>`` prints every thread's Python stack of a node process on its stderr
(its log under ``servo-ros run``): what a stuck node is doing, even with the GIL held."""


def _fd2() -> TextIO:
    """The process's own stderr (file descriptor 2) for :mod:`faulthandler`, which writes to a
    descriptor: ``sys.stderr`` may be a stream without one (pytest's ``capsys``)."""
    return sys.__stderr__ if sys.__stderr__ is not None else sys.stderr


def dump_stacks_on_signal() -> None:
    """Print every thread's stack on stderr at :data:`STACKS_SIGNAL`; the process runs on.

    :mod:`faulthandler`'s handler is C and needs no GIL, like :func:`limit_teardown`.
    """
    faulthandler.register(STACKS_SIGNAL, file=_fd2(), all_threads=True, chain=False)


def limit_teardown(limit: float = TEARDOWN_LIMIT) -> None:
    """End this process with status 0 and its threads' stacks on stderr if it has not exited
    in ``limit`` [s].

    Called once a node's work is done (summary written, publishers flushed), before the
    middleware teardown.  That teardown runs in C with the GIL held: a hang there (seen about
    once in a hundred Ctrl-C of a busy machine, in ``rcl_node_fini``) lets no signal handler
    and no Python thread run, and the process would wait for ``ros2 launch``'s SIGKILL.
    :mod:`faulthandler`'s watchdog, a C thread that needs no GIL, prints every thread's
    Python stack at ``limit``; :data:`EXIT_AFTER_DUMP` later a POSIX timer's thread calls
    ``_exit(0)``: the node did its work, and ``ros2 launch`` should not report a stuck
    middleware teardown as a crash.  Where that timer cannot be made, faulthandler exits
    with status 1 instead.  Calling it again restarts the limit.
    """
    global _exit_timer
    if _exit_timer is not None:
        _exit_timer.cancel()
    _exit_timer = _ExitTimer.start(limit + EXIT_AFTER_DUMP, 0)
    faulthandler.dump_traceback_later(limit, exit=_exit_timer is None, file=_fd2())


def _lift_teardown_limit() -> None:
    global _exit_timer
    faulthandler.cancel_dump_traceback_later()
    if _exit_timer is not None:
        _exit_timer.cancel()
        _exit_timer = None


@contextlib.contextmanager
def teardown_limit(limit: float = TEARDOWN_LIMIT) -> Iterator[None]:
    """:func:`limit_teardown` for a block after which the process runs on (the launcher's own
    node in ``servo-ros run`` and in tests): the limit is lifted when the block ends."""
    limit_teardown(limit)
    try:
        yield
    finally:
        _lift_teardown_limit()


EXIT_AFTER_DUMP = 0.2
"""[s] from faulthandler's stack dump to the ``_exit`` of :func:`limit_teardown`."""


class _ExitTimer:
    """A ``timer_create(SIGEV_THREAD)`` timer whose thread calls libc's ``_exit(status)``.

    Written with ctypes because no Python code may run when it fires (the GIL may be held
    for good): the timer thread calls ``_exit`` itself, its ``union sigval`` argument being
    the status (x86-64 and aarch64 pass both in the first integer register).
    """

    _SIGEV_THREAD = 2
    _CLOCK_MONOTONIC = 1

    def __init__(self, libc: ctypes.CDLL, timer: ctypes.c_void_p) -> None:
        self._libc, self._timer = libc, timer

    @classmethod
    def start(cls, seconds: float, status: int) -> _ExitTimer | None:
        """Arm the timer; None where it cannot be made (not Linux/glibc)."""
        try:
            libc = ctypes.CDLL('libc.so.6', use_errno=True)
            sev = _Sigevent(
                sigev_value=status or None,
                sigev_notify=cls._SIGEV_THREAD,
                function=ctypes.cast(libc._exit, ctypes.c_void_p).value,
            )
            timer = ctypes.c_void_p()
            if libc.timer_create(cls._CLOCK_MONOTONIC, ctypes.byref(sev), ctypes.byref(timer)):
                return None
            sec = int(seconds)
            when = _Itimerspec(_Timespec(0, 0), _Timespec(sec, int((seconds - sec) * 1e9)))
            if libc.timer_settime(timer, 0, ctypes.byref(when), None):
                libc.timer_delete(timer)
                return None
        except (OSError, AttributeError):
            return None
        return cls(libc, timer)

    def cancel(self) -> None:
        self._libc.timer_delete(self._timer)


class _Sigevent(ctypes.Structure):
    """glibc's ``struct sigevent`` (64 bytes) with the ``SIGEV_THREAD`` member."""

    _fields_ = (
        ('sigev_value', ctypes.c_void_p),
        ('sigev_signo', ctypes.c_int),
        ('sigev_notify', ctypes.c_int),
        ('function', ctypes.c_void_p),
        ('attribute', ctypes.c_void_p),
        ('_pad', ctypes.c_int * 8),
    )


class _Timespec(ctypes.Structure):
    _fields_ = (('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long))


class _Itimerspec(ctypes.Structure):
    _fields_ = (('it_interval', _Timespec), ('it_value', _Timespec))


_exit_timer: _ExitTimer | None = None


def process_usage() -> dict[str, object]:
    """CPU time [s] and context switches of this process so far (all its threads)."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    policy = os.sched_getscheduler(0)
    return {
        'pid': os.getpid(),
        'policy': {os.SCHED_FIFO: 'SCHED_FIFO', os.SCHED_RR: 'SCHED_RR'}.get(policy, 'other'),
        'priority': os.sched_getparam(0).sched_priority,
        'cpu_user_s': ru.ru_utime,
        'cpu_system_s': ru.ru_stime,
        'voluntary_switches': ru.ru_nvcsw,
        'involuntary_switches': ru.ru_nivcsw,
        'cpus': sorted(os.sched_getaffinity(0)),
    }


# -- executors and the spin loop ------------------------------------------------------------
def make_executor(context: rclpy.Context | None = None) -> Executor:
    """The executor chosen by ``SERVO_ROS_EXECUTOR`` (default: EventsExecutor)."""
    kind = os.environ.get(ENV_EXECUTOR, 'events')
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind != 'events':
        msg = f'{ENV_EXECUTOR} = {kind!r} is not one of events, single'
        raise ConfigError(msg)
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)


def _noop() -> None:
    return None


def _drain_queued(executor: Executor) -> Callable[[], None] | None:
    """A call that handles everything queued in ``executor`` and returns (None if unknown).

    The EventsExecutor runs its events in order: a task queued behind them completes once
    they are all handled, and spinning until it completes involves no timed wait (a timed
    wait that expires costs ~90 us here: the 50 us default timer slack and a context switch).

    It spins ``spin_once(timeout_sec=0)`` until the task is done, twice, as
    ``spin_until_future_complete(task)`` does (it stops at a second task, the first one's
    done callback: a subscription's messages may be queued behind the first task), but not
    with it: that call (rclpy 7.1.6) keeps ~140 B per call for good, 24 B of it Python
    objects, which the readers off the critical path, calling this a few hundred times per
    second, turned into ~0.5 MiB/min each (``tests/ros/test_spinning.py``).  Both raise
    ``ExternalShutdownException`` once the context is shut down.
    """
    if type(executor).__name__ != 'EventsExecutor':
        return None
    create_task = executor.create_task
    spin_once = executor.spin_once

    def run() -> None:
        for _ in range(2):
            task = create_task(_noop)
            while not task.done():
                spin_once(timeout_sec=0.0)

    return run


def spin_nodes(
    nodes: Sequence[ServoNode],
    executor: Executor,
    stop: StopFlag,
    *,
    until: Callable[[], bool] | None = None,
) -> None:
    """Spin ``nodes`` until ``stop`` is set or ``until()`` is true.

    The executor waits for work at most until the earliest node deadline; a deadline closer
    than :data:`SPIN_MARGIN` is met by a busy wait so that timed nodes (the real-time plant)
    run on time.  Diagnostics go out from here, at wall rate, never per sample.

    When every node accepts a delay (``batch_wait > 0``: readers off the critical path, each
    in its own process) the loop sleeps instead: it handles everything that queued up, then
    sleeps ``batch_wait`` (or until the next deadline).  The process then wakes a few hundred
    times per second instead of once per message, which leaves the CPU to the round trip.
    """
    batch = min((n.batch_wait for n in nodes), default=0.0)
    drain_all = _drain_queued(executor) if batch > 0.0 else None
    if drain_all is not None:
        _spin_batched(nodes, drain_all, stop, batch, until)
        return
    perf = time.perf_counter
    spin_once = executor.spin_once
    done = until if until is not None else (lambda: any(n.done for n in nodes))
    bus = _bus_of(nodes)
    events = _drain_queued(executor) or (lambda: spin_once(timeout_sec=0.0))
    while not stop.is_set:
        if bus is not None and bus.queue:
            bus.run()  # the container's in-process topics ...
            events()  # ... and then whatever arrived through DDS meanwhile
        else:
            now = perf()
            dl = min(n.deadline for n in nodes)
            wait = dl - now
            if wait > SPIN_MARGIN:
                spin_once(timeout_sec=min(wait - SPIN_MARGIN, MAX_WAIT))
                if stop.is_set:
                    break
            elif wait > 0.0:
                while perf() < dl:
                    pass
        now = perf()
        for n in nodes:
            if now >= n.deadline:
                n.poll(now)
        for n in nodes:
            # never just before a deadline: a report takes up to ~0.3 ms (real-time plant)
            if now >= n._diag_next and min(m.deadline for m in nodes) - perf() > DIAG_GUARD:
                n.publish_diagnostics(now)
        if done():
            break


def _bus_of(nodes: Iterable[ServoNode]) -> LocalBus | None:
    return next((n.bus for n in nodes if getattr(n, 'bus', None) is not None), None)


def _spin_batched(
    nodes: Sequence[ServoNode],
    drain_all: Callable[[], None],
    stop: StopFlag,
    batch: float,
    until: Callable[[], bool] | None,
) -> None:
    perf = time.perf_counter
    sleep = time.sleep
    done = until if until is not None else (lambda: any(n.done for n in nodes))
    bus = _bus_of(nodes)
    while not stop.is_set:
        drain_all()
        while bus is not None and bus.queue:
            bus.run()
        now = perf()
        for n in nodes:
            if now >= n.deadline:
                n.poll(now)
            if now >= n._diag_next:
                n.publish_diagnostics(now)
        if done():
            break
        wait = min(batch, min(n.deadline for n in nodes) - perf())
        if wait > 0.0:
            sleep(wait)


def drain(
    executor: Executor,
    nodes: Iterable[ServoNode],
    *,
    idle: float = 0.1,
    limit: float = 3.0,
    settled: Callable[[], bool] | None = None,
    idle_unsettled: float = 1.0,
) -> None:
    """Handle what is still queued: spin until nothing arrived for ``idle`` [s].

    While ``settled()`` is false (a reader still expects messages that are on their way,
    e.g. the recorder the monitor's last samples), the quiet period is ``idle_unsettled``.
    At most ``limit`` [s] in all.
    """
    perf = time.perf_counter
    t_end = perf() + limit
    nodes = list(nodes)
    bus = _bus_of(nodes)

    def activity() -> int:
        return sum(sum(n.counters.values()) for n in nodes) + (bus.delivered if bus else 0)

    last = activity()
    quiet_since = perf()
    while perf() < t_end:
        try:
            if bus is not None and bus.queue:
                bus.run()
            else:
                executor.spin_once(timeout_sec=idle / 4)
        except (ROSInterruptException, KeyboardInterrupt):
            break
        cur = activity()
        if cur != last:
            last, quiet_since = cur, perf()
            continue
        quiet = perf() - quiet_since
        if quiet >= idle and (settled is None or quiet >= idle_unsettled or settled()):
            break


def flush_publishers(nodes: Iterable[ServoNode], *, limit: float = 2.0) -> bool:
    """Wait until every reader acknowledged what the nodes published (at most ``limit`` [s]).

    A node that exits right after publishing would otherwise take undelivered samples with
    it (a monitor or recorder that is behind loses the end of the run).
    """
    from rclpy.duration import Duration

    t_end = time.perf_counter() + limit
    ok = True
    for n in nodes:
        for pub in n.publishers:
            left = max(0.0, t_end - time.perf_counter())
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
    return ok


def _threads() -> list[int]:
    """Thread ids of this process (``os.sched_set*(0, ...)`` changes the calling thread
    only; the middleware's receive threads exist already)."""
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        return [0]


def pin_cpus() -> tuple[int, ...]:
    """Pin every thread of this process to the CPUs in ``SERVO_ROS_CPUS`` (if set).

    Threads created later inherit the mask.  Returns the CPUs (empty: unchanged).
    """
    raw = os.environ.get(ENV_CPUS, '')
    try:
        cpus = tuple(sorted({int(c) for c in raw.split(',') if c.strip()}))
    except ValueError:
        return ()
    if not cpus:
        return ()
    for tid in _threads():
        with contextlib.suppress(OSError):  # a thread that just ended
            os.sched_setaffinity(tid, cpus)
    return cpus


def realtime_priority(nodes: Sequence[ServoNode]) -> None:
    """Give this process ``SCHED_FIFO`` (``SERVO_ROS_RT_PRIORITY``) for real-time nodes.

    Every thread gets it: a sample reaches the node through the middleware's receive
    thread, which would otherwise wait behind any ordinary process.  The timer slack of the
    real-time nodes is also set to 1 ns (default 50 us: a timed wait ends up to that late).
    """
    rt = [n for n in nodes if n.kind in RT_NODES and n.values.get('mode') == 'realtime']
    if not rt:
        return
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL('libc.so.6', use_errno=True).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK
    raw = os.environ.get(ENV_RT_PRIORITY, '')
    if not raw:
        return
    try:
        prio = int(raw)
        if not any(n.kind == 'plant' for n in rt):
            prio = max(1, prio - 1)  # the plant's deadlines come first (see RT_NODES)
        param = os.sched_param(prio)
        os.sched_setscheduler(0, os.SCHED_FIFO, param)
    except (ValueError, OSError) as exc:
        rt[0].get_logger().warning(f'{ENV_RT_PRIORITY}={raw!r}: no real-time priority ({exc})')
        return
    for tid in _threads():
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
    rt[0].get_logger().info(f'SCHED_FIFO priority {prio} (all threads)')


def freeze_heap() -> None:
    """Collect once, then move every object that exists into the permanent generation.

    The set-up (imports, rclpy, scipy, c*) leaves ~10^5 objects that the cyclic collector
    would traverse at every full collection: a pause of several milliseconds at random
    steps.  Frozen, they are never traversed again; what the run allocates is still
    collected as usual.
    """
    gc.collect()
    gc.freeze()
