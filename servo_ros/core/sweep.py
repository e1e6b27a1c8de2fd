"""Where the chunks of a sweep run: this process, the local cores, or a Dask cluster.

A sweep is a list of independent tasks (one chunk of parameter sets each) and a top-level
function; every task carries its own seed, so the results depend on the tasks only, never on
the layout.  :func:`run_tasks` returns the results in task order and the indices of the tasks
that could not be computed (a worker lost twice, a pool broken): the caller counts the
missing trajectories and says so, nothing is dropped silently.

Dask (``pip install 'servo_ros[robust]'``, ``dask[distributed]``) is imported only when a
Dask layout is asked for.  Every task runs with one BLAS thread (``threadpoolctl``, in the same
extra), as Dask workers do anyway: a multi-threaded matrix product rounds differently, and the
layout must not change the numbers.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import enum
import os
import re
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from servo_ros.errors import ConfigError, check_int_range
from servo_ros.extras import require

__all__ = [
    'Layout',
    'LayoutKind',
    'Runner',
    'SweepOutcome',
    'blas_single_thread',
    'default_workers',
    'parse_dask',
    'run_tasks',
]

T = TypeVar('T')
R = TypeVar('R')

_ADDRESS = re.compile(r'^(tcp|tls|inproc|ucx|ws|wss)://[^\s/]+$')


def blas_single_thread() -> contextlib.AbstractContextManager[object]:
    """A context with one BLAS/OpenMP thread (``threadpoolctl``; a no-op without it)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - the robust extra brings it
        return contextlib.nullcontext()
    out: contextlib.AbstractContextManager[object] = threadpool_limits(limits=1)
    return out


class _OneThread:
    """``fn`` run with one BLAS thread (picklable when ``fn`` is a module-level function)."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def __call__(self, task: Any) -> Any:
        with blas_single_thread():
            return self.fn(task)


class LayoutKind(enum.Enum):
    """How the tasks are spread."""

    SERIAL = 'serial'
    """One after the other in this process."""
    PROCESSES = 'processes'
    """A pool of local worker processes (``concurrent.futures``)."""
    DASK_LOCAL = 'dask_local'
    """A ``distributed.LocalCluster`` started for the sweep."""
    DASK = 'dask'
    """An existing Dask scheduler at ``address``."""


def default_workers() -> int:
    """Local cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Layout:
    """A place to run a sweep.

    Parameters
    ----------
    kind : LayoutKind
        Serial, local processes, a local Dask cluster or a Dask scheduler.
    workers : int
        Worker processes (serial: 1; an existing cluster: ignored, 0).
    address : str
        Scheduler address (``tcp://host:8786``) for :attr:`LayoutKind.DASK`.
    retries : int
        Times a task whose worker was lost is tried again.
    """

    kind: LayoutKind = LayoutKind.SERIAL
    workers: int = 1
    address: str = ''
    retries: int = 2

    def __post_init__(self) -> None:
        if not isinstance(self.kind, LayoutKind):
            msg = f'layout {self.kind!r} is not one of {", ".join(k.value for k in LayoutKind)}'
            raise ConfigError(msg)
        check_int_range('retries', self.retries, 0, 100)
        if self.kind is LayoutKind.DASK:
            if not _ADDRESS.match(self.address):
                msg = (
                    f'--dask {self.address!r} is not a scheduler address: use '
                    'tcp://HOST:PORT, local or local:N'
                )
                raise ConfigError(msg)
        else:
            check_int_range('workers', self.workers, 1, 4096)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description."""
        out: dict[str, object] = {'kind': self.kind.value, 'workers': self.workers}
        if self.address:
            out['address'] = self.address
        return out


def parse_dask(text: str) -> Layout:
    """The layout of ``--dask TEXT``: ``local``, ``local:N`` or a scheduler address."""
    if text == 'local':
        return Layout(LayoutKind.DASK_LOCAL, workers=default_workers())
    if text.startswith('local:'):
        n = text.partition(':')[2]
        if not n.isdigit():
            msg = f'--dask {text!r}: local:N needs a whole number of workers N >= 1'
            raise ConfigError(msg)
        return Layout(LayoutKind.DASK_LOCAL, workers=int(n))
    if '://' not in text:
        text = f'tcp://{text}'
    return Layout(LayoutKind.DASK, workers=0, address=text)


@dataclass(frozen=True)
class SweepOutcome:
    """Results of a sweep, in task order.

    Attributes
    ----------
    results : list
        One result per task, None where the task is missing.
    missing : tuple of int
        Indices of the tasks without a result.
    errors : tuple of str
        One line per missing task: why.
    retried : int
        Task runs started again after a lost worker or a broken pool.
    """

    results: list[Any]
    missing: tuple[int, ...] = ()
    errors: tuple[str, ...] = ()
    retried: int = 0
    layout: dict[str, object] = field(default_factory=dict)


def _serial(fn: Callable[[T], R], tasks: Sequence[T], tick: Callable[[], None]) -> SweepOutcome:
    out: list[Any] = []
    for t in tasks:
        out.append(fn(t))
        tick()
    return SweepOutcome(out)


def _pool(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    todo: Sequence[int],
    workers: int,
    results: list[Any],
    errors: dict[int, str],
    tick: Callable[[], None],
) -> list[int]:
    """Run tasks ``todo`` in one pool; the indices whose worker was lost."""
    failed: list[int] = []
    with cf.ProcessPoolExecutor(max_workers=min(workers, len(todo))) as pool:
        futs = {pool.submit(fn, tasks[i]): i for i in todo}
        for fut in cf.as_completed(futs):
            i = futs[fut]
            try:
                results[i] = fut.result()
                errors.pop(i, None)
                tick()
            except cf.process.BrokenProcessPool as exc:
                failed.append(i)
                errors[i] = f'worker process lost ({exc})'
    return sorted(failed)


def _processes(
    fn: Callable[[T], R], tasks: Sequence[T], layout: Layout, tick: Callable[[], None]
) -> SweepOutcome:
    """A lost worker breaks the whole pool (every pending task fails with it): the failed
    tasks are tried again in a fresh pool, and in the last retry each in a pool of its own,
    so only a task that itself kills its worker ends up missing."""
    results: list[Any] = [None] * len(tasks)
    errors: dict[int, str] = {}
    todo = _pool(fn, tasks, range(len(tasks)), layout.workers, results, errors, tick)
    retried = 0
    for attempt in range(1, layout.retries + 1):
        if not todo:
            break
        retried += len(todo)
        if attempt < layout.retries:
            todo = _pool(fn, tasks, todo, layout.workers, results, errors, tick)
        else:
            todo = [i for i in todo if _pool(fn, tasks, [i], 1, results, errors, tick)]
    return SweepOutcome(
        results, tuple(todo), tuple(errors[i] for i in todo), retried, layout.to_dict()
    )


def _client(layout: Layout) -> tuple[Any, Any]:
    require('distributed', '--dask')
    from distributed import Client, LocalCluster

    if layout.kind is LayoutKind.DASK_LOCAL:
        cluster = LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=layout.workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=50,
        )
        return Client(cluster), cluster  # type: ignore[no-untyped-call]
    try:
        return Client(layout.address, timeout='5s'), None  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        text = ' '.join(str(exc).split())[:160]
        msg = f'cannot reach the Dask scheduler at {layout.address!r}: {text}'
        raise ConfigError(msg) from None


def _dask(
    client: Any, fn: Callable[[T], R], tasks: Sequence[T], layout: Layout, tick: Callable[[], None]
) -> SweepOutcome:
    from distributed import as_completed

    results: list[Any] = [None] * len(tasks)
    errors: dict[int, str] = {}
    desc = layout.to_dict()
    desc['workers'] = len(client.scheduler_info().get('workers', {}))
    name = getattr(getattr(fn, 'fn', fn), '__name__', 'task')
    token = uuid.uuid4().hex[:8]
    keys = [f'{name}-{i}-{token}' for i in range(len(tasks))]  # readable in a KilledWorker
    futs = client.map(fn, list(tasks), key=keys, retries=layout.retries, pure=False)
    index = {f.key: i for i, f in enumerate(futs)}
    for fut in as_completed(futs):  # type: ignore[no-untyped-call]
        _collect(fut, index[fut.key], results, errors, tick)
    # A dying worker counts against every task it held, not only the one that killed it: an
    # innocent task that shared a worker with the culprit can be given up with it.  Each given
    # up task is tried once more, alone, so only a task that itself kills a worker is missing.
    retried = len(errors)
    for i in sorted(errors):
        del errors[i]
        fut = client.submit(fn, tasks[i], key=f'{keys[i]}-alone', retries=layout.retries)
        _collect(fut, i, results, errors, tick)
    missing = tuple(sorted(errors))
    return SweepOutcome(results, missing, tuple(errors[i] for i in missing), retried, desc)


def _collect(
    fut: Any, i: int, results: list[Any], errors: dict[int, str], tick: Callable[[], None]
) -> None:
    """Result of one Dask future into ``results[i]``, or its failure into ``errors[i]``."""
    try:
        results[i] = fut.result()
        tick()
    except ConfigError:
        raise
    except Exception as exc:  # KilledWorker (lost more than `retries` times), CommClosedError
        errors[i] = f'{type(exc).__name__}: {" ".join(str(exc).split())[:120]}'


class Runner:
    """An open layout: the Dask client (and local cluster) live as long as the ``with`` block.

    Parameters
    ----------
    layout : Layout
        Where to run.

    Raises
    ------
    ConfigError
        On entering: Dask asked for but not installed, or the scheduler cannot be reached.
    """

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self._client: Any = None
        self._cluster: Any = None

    def __enter__(self) -> Runner:
        if self.layout.kind in (LayoutKind.DASK, LayoutKind.DASK_LOCAL):
            self._client, self._cluster = _client(self.layout)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def preload(self, module: str) -> None:
        """Import ``module`` on every Dask worker now (no-op for the local layouts)."""
        if self._client is not None:
            import importlib

            self._client.run(importlib.import_module, module)

    def run(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        progress: Callable[[int, int], None] | None = None,
    ) -> SweepOutcome:
        """Run ``fn`` on every task, results in task order.

        Parameters
        ----------
        fn : callable
            A module-level function (it is pickled to the workers).
        tasks : sequence
            Picklable task descriptions.
        progress : callable, optional
            ``progress(done, total)`` after each finished task.
        """
        layout = self.layout
        done = [0]
        fn = _OneThread(fn)

        def tick() -> None:
            done[0] += 1
            if progress is not None:
                progress(done[0], len(tasks))

        if layout.kind is LayoutKind.SERIAL or (
            layout.kind is LayoutKind.PROCESSES and (layout.workers == 1 or len(tasks) <= 1)
        ):
            out = _serial(fn, tasks, tick)
            return SweepOutcome(out.results, layout=layout.to_dict())
        if layout.kind is LayoutKind.PROCESSES:
            return _processes(fn, tasks, layout, tick)
        if self._client is None:
            msg = 'a Dask layout runs inside `with Runner(layout) as runner:`'
            raise ConfigError(msg)
        return _dask(self._client, fn, tasks, layout, tick)


def run_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    layout: Layout,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> SweepOutcome:
    """Run ``fn`` on every task where ``layout`` says (one :class:`Runner` for this call)."""
    with Runner(layout) as runner:
        return runner.run(fn, tasks, progress=progress)
