"""What a servo_ros run is: the nodes, their CPUs and the options of ``servo-ros run``.

:class:`RunOptions` is the validated value the launcher (:mod:`servo_ros.ros.launcher`)
runs; :func:`cpu_layout` places the node processes on the CPUs.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from servo_ros.errors import ConfigError
from servo_ros.interface import STARTUP_TIMEOUT

__all__ = [
    'CRITICAL_NODES',
    'LOOP_NODES',
    'STALL_TIMEOUT',
    'RunOptions',
    'cpu_layout',
    'recorder_available',
]

LOOP_NODES = ('controller', 'reference', 'monitor', 'plant')
STALL_TIMEOUT = 60.0
"""[s] (wall) longest time a started plant may report no new step before the run is ended as
hung (:meth:`~servo_ros.ros.launcher.LoopRun.wait_done`).  A held state waits at most
``FLOW_TIMEOUT`` (10 s), a missing command at most the watchdog; a stopped plant process or
one stuck in C does not report at all."""


def recorder_available() -> bool:
    """Whether ``servo_ros.nodes.recorder`` (the bag recorder) exists."""
    return importlib.util.find_spec('servo_ros.nodes.recorder') is not None


CRITICAL_NODES = ('plant', 'controller')
"""The two ends of the lockstep round trip (state -> command -> next state)."""


def cpu_layout(names: Sequence[str], cpus: Sequence[int]) -> dict[str, tuple[int, ...]]:
    """CPUs of each process: the round trip on one CPU, everything else on the others.

    In lockstep only one of plant and controller works at a time, so they share the first
    CPU: a wake-up on the same CPU costs a context switch, a wake-up on another CPU also an
    inter-processor interrupt (on this 2-CPU VM a bare ping-pong runs 1.6x faster with both
    ends on one CPU).  The readers off the critical path (monitor, recorder, reference,
    which publishes ahead) get the remaining CPUs, so that they never preempt the round
    trip.  With one CPU, or for the composed container, nothing is pinned (empty dict).

    A node pins itself (``SERVO_ROS_CPUS``, all its threads) once it is set up: numpy's
    BLAS sizes its thread pool from the CPUs at import, and another pool size changes the
    rounding of the monitor's c* (by ~1e-16), so that its output would differ from an
    unpinned monitor's (a replay of the run).
    """
    cpus = sorted(cpus)
    if len(cpus) < 2:
        return {}
    first, rest = (cpus[0],), tuple(cpus[1:])
    return {n: first if n in CRITICAL_NODES else rest for n in names if n != 'container'}


@dataclass(frozen=True)
class RunOptions:
    """What to run.

    Attributes
    ----------
    scenario : str
        Scenario name (``config/scenarios``).
    duration : float or None
        Override [s]: simulated in lockstep, wall in real time.
    realtime : bool
        Wall-clock pacing instead of lockstep.
    composed : bool
        Every node in one container process.
    bag : Path or None
        Record a bag there (needs the recorder node).
    extra_files : tuple of Path
        Parameter files applied after the scenario.
    nodes : tuple of str
        Nodes to start (default: the whole loop).
    run_dir : Path or None
        Where the parameter file, logs and node summaries go (default: a new temp dir).
    domain_id : int or None
        Force this ROS domain id (default: a free one).
    executor : str or None
        ``SERVO_ROS_EXECUTOR`` for the nodes (``events`` or ``single``).
    rt_priority : int or None
        Real time: ``SCHED_FIFO`` priority of the plant, controller and reference.
    pin_cpus : bool
        Pin the node processes to CPUs (:func:`cpu_layout`; one process per node only).
    namespace : str
        ROS namespace of the loop (``-r __ns:=``): its topics and services move with it, so
        loops in different namespaces share a domain without cross-talk.
    startup_timeout : float
        Longest wait [s] (wall) for the nodes to be ready and the plant to start.
    stall_timeout : float
        Longest time [s] (wall) the started plant may report no new step: the run is then
        ended with an error, after every node process printed its stacks to its log.
    foxglove : int or None
        Also run the Foxglove bridge (``servo_ros.nodes.bridge``) on this port (0: any free
        port); one process per node only.
    """

    scenario: str = 'large_step'
    duration: float | None = None
    realtime: bool = False
    composed: bool = False
    bag: Path | None = None
    extra_files: tuple[Path, ...] = ()
    nodes: tuple[str, ...] = LOOP_NODES
    run_dir: Path | None = None
    domain_id: int | None = None
    executor: str | None = None
    rt_priority: int | None = None
    pin_cpus: bool = True
    startup_timeout: float = STARTUP_TIMEOUT
    stall_timeout: float = STALL_TIMEOUT
    grace: float = 10.0
    namespace: str = '/'
    foxglove: int | None = None

    def __post_init__(self) -> None:
        ns = self.namespace
        tokens = [t for t in ns.strip('/').split('/') if t]
        if '//' in ns or not all(t.isidentifier() for t in tokens):
            msg = (
                f'--namespace {ns!r} is not a ROS namespace: names of letters, digits and _ '
                "separated by '/', not starting with a digit (e.g. /table1)"
            )
            raise ConfigError(msg)
        object.__setattr__(self, 'namespace', '/' + '/'.join(tokens))
        if self.foxglove is not None and not 0 <= self.foxglove <= 65535:
            msg = f'--foxglove {self.foxglove}: not a TCP port (0..65535)'
            raise ConfigError(msg)
        if self.foxglove is not None and self.composed:
            msg = '--foxglove: not with --composed (the bridge runs as its own process)'
            raise ConfigError(msg)
        bad = [n for n in self.nodes if n not in LOOP_NODES]
        if bad or 'plant' not in self.nodes:
            msg = f'parameter {"nodes"!r} = {self.nodes!r}: must include plant, known {LOOP_NODES}'
            raise ConfigError(msg)
