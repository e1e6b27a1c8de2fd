"""Plant-side helpers: command validation, step log, real-time statistics, flow control.

Pure Python and numpy (no rclpy), so the rules are easy to read and to test.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from servo_ros.ros.spill import BLOCK_ROWS, SpillLog

__all__ = [
    'HIST_BINS',
    'STEP_DTYPE',
    'CommandGate',
    'FlowGate',
    'PeriodStats',
    'StepLog',
    'percentiles',
]

F64 = NDArray[np.float64]


class CommandGate:
    """Decides whether a drive command may reach the integrator.

    A command is rejected, with the reason as the counter name, when

    * ``malformed``: it does not carry exactly one effort for joint ``'table'``;
    * ``non_finite``: the drive is NaN or infinite;
    * ``out_of_range``: ``|drive|`` exceeds ``max_abs`` [V];
    * ``past``: its stamp is older than the state it must answer (lockstep: the current state;
      real time: older than or equal to the last accepted command);
    * ``future``: its stamp is newer than the latest published state.

    Parameters
    ----------
    max_abs : float
        Largest sane drive [V].
    lockstep : bool
        Lockstep (the stamp must equal the current state's) or real time.
    """

    def __init__(self, max_abs: float, *, lockstep: bool) -> None:
        self.max_abs = max_abs
        self.lockstep = lockstep
        self.last_accepted = -1

    def reason(self, names: object, effort: object, stamp: int, current: int) -> str:
        """``''`` if the command is valid (and then it counts as accepted), else the reason."""
        try:
            ok_shape = len(effort) == 1 and list(names) == ['table']  # type: ignore[arg-type, call-overload]
        except TypeError:
            ok_shape = False
        if not ok_shape:
            return 'malformed'
        drive = float(effort[0])  # type: ignore[index]
        if not math.isfinite(drive):
            return 'non_finite'
        if abs(drive) > self.max_abs:
            return 'out_of_range'
        if stamp > current:
            return 'future'
        if (self.lockstep and stamp < current) or stamp <= self.last_accepted:
            return 'past'
        self.last_accepted = stamp
        return ''


STEP_DTYPE = np.dtype(
    [
        ('stamp_ns', np.int64),
        ('theta', np.float64),
        ('omega', np.float64),
        ('drive', np.float64),
        ('applied', np.float64),
    ]
)
"""One :class:`StepLog` row (40 B): stamp [ns] (int64: system-time stamps do not fit
float64 exactly), state [rad], [rad/s] before the step, command and applied drive [V]."""


class StepLog:
    """Per-step record of the plant: stamp, state before the step, command and applied drive.

    Row k holds the state at ``t_k`` (what the plant published), the command that answered
    it and the drive the power stage applied over ``[t_k, t_k+1)`` -- the same rows as
    :func:`servo_ros.core.simulate.simulate`.

    The rows live in a :class:`~servo_ros.ros.spill.SpillLog`: one block of at most
    :data:`~servo_ros.ros.spill.BLOCK_ROWS` rows in RAM, the rest in an unnamed temporary
    file, so memory does not grow with the run.  Call :meth:`close` at the end.

    Parameters
    ----------
    capacity : int
        Expected number of steps (0: unknown); a run shorter than one block never touches
        the disk.
    directory : str or Path, optional
        Where the temporary file goes (the run directory; default ``$TMPDIR``).
    """

    def __init__(self, capacity: int, *, directory: str | Path | None = None) -> None:
        rows = BLOCK_ROWS if capacity <= 0 else min(max(capacity, 1024), BLOCK_ROWS)
        self._rows = SpillLog(STEP_DTYPE, block=rows, directory=directory)

    def add(self, stamp_ns: int, theta: float, omega: float, drive: float, applied: float) -> None:
        """Append one step."""
        self._rows.append((stamp_ns, theta, omega, drive, applied))

    def __len__(self) -> int:
        return len(self._rows)

    def array(self) -> NDArray[np.void]:
        """Every row so far (:data:`STEP_DTYPE`), oldest first: a copy, read back from disk."""
        return self._rows.array()

    def save(self, path: Path) -> None:
        """Write ``stamp_ns``, ``theta`` [rad], ``omega`` [rad/s], ``drive``, ``applied`` [V]."""
        a = self._rows.array()
        np.savez(
            path,
            stamp_ns=a['stamp_ns'],
            theta=a['theta'],
            omega=a['omega'],
            drive=a['drive'],
            applied=a['applied'],
        )

    def close(self) -> None:
        """Delete the temporary file (idempotent); nothing can be added or saved afterwards."""
        self._rows.close()


def percentiles(x: F64) -> dict[str, float]:
    """p50, p99 and max of ``x`` (NaN if empty)."""
    if x.size == 0:
        return {'p50': math.nan, 'p99': math.nan, 'max': math.nan}
    p50, p99 = np.percentile(x, [50.0, 99.0])
    return {'p50': float(p50), 'p99': float(p99), 'max': float(np.max(x))}


HIST_BINS = 20_000
"""Live percentiles: 1 us bins up to 20 ms (larger values count in the last bin)."""
SENT_RING = 4096
"""States whose send times :class:`PeriodStats` keeps for exact command latencies."""


class PeriodStats:
    """Achieved period, its jitter, command latency and late/missed steps (real time).

    The step times, lateness and latencies are kept for the exact end-of-run figures
    (:meth:`report`) and ``plant_realtime.npz`` in :class:`~servo_ros.ros.spill.SpillLog`
    (one block in RAM, the rest in an unnamed temporary file): memory does not grow with the
    run.  The live
    figures (:meth:`live`) come from running sums and histograms.  Call :meth:`close` at the
    end.

    Parameters
    ----------
    h : float
        Nominal period [s].
    late_after : float
        A step that runs more than this after its deadline is *late* [s].
    directory : str or Path, optional
        Where the temporary files go (the run directory; default ``$TMPDIR``).
    """

    def __init__(
        self, h: float, *, late_after: float, directory: str | Path | None = None
    ) -> None:
        self.h = h
        self.late_after = late_after
        self._t = SpillLog(np.float64, directory=directory)  # perf_counter of each step [s]
        self._lat = SpillLog(np.float64, directory=directory)  # command latencies [s]
        self._behind = SpillLog(np.float64, directory=directory)  # lateness of each step [s]
        self.t_first = self.t_last = math.nan
        """perf_counter time [s] of the first and of the latest step (NaN: none yet)."""
        self.n_steps = 0
        """Steps recorded."""
        self._late = 0
        # running figures for live reports (report() scans everything: milliseconds at
        # 60 000 steps, too slow to run twice a second inside a 1 kHz loop)
        self._jit_hist = np.zeros(HIST_BINS + 1, dtype=np.int64)
        self._lat_hist = np.zeros(HIST_BINS + 1, dtype=np.int64)
        self._jit_max = self._lat_max = 0.0
        self._sums = [0.0] * 4  # sum of: period, period^2, x_k = t_k - t_0, k x_k
        self._final: tuple[int, int, dict[str, float]] | None = None  # report() and its counts
        self._sent = np.zeros(SENT_RING)  # perf_counter when state k % SENT_RING was sent
        self._sent_k = np.full(SENT_RING, -1, dtype=np.int64)  # which k each slot holds

    def step(self, now: float, lateness: float) -> None:
        """A step ran at ``now`` (perf_counter [s]), ``lateness`` [s] after its deadline."""
        n = self.n_steps
        if n:
            per = now - self.t_last
            jit = abs(per - self.h)
            self._jit_hist[min(int(jit * 1e6), HIST_BINS)] += 1
            if jit > self._jit_max:
                self._jit_max = jit
            x = now - self.t_first
            s = self._sums
            s[0] += per
            s[1] += per * per
            s[2] += x
            s[3] += n * x
        else:
            self.t_first = now
        self._t.append(now)
        self._behind.append(lateness)
        self.t_last = now
        self.n_steps = n + 1
        if lateness > self.late_after:
            self._late += 1

    def sent(self, k: int, now: float) -> None:
        """State ``k`` (its step index) was published at ``now`` (perf_counter [s])."""
        self._sent[k % SENT_RING] = now
        self._sent_k[k % SENT_RING] = k

    def answered(self, k: int, now: float) -> float:
        """A command answering state ``k`` arrived at ``now`` (perf_counter [s]).

        Records and returns its latency [s]: ``now`` less the time :meth:`sent` recorded for
        state ``k``, exact for the last :data:`SENT_RING` states.  For an older state (a
        command more than ``SENT_RING`` periods late) the send time is taken as nominal,
        ``k`` periods before the newest state's.
        """
        i = k % SENT_RING
        if self._sent_k[i] == k:
            t = self._sent[i]
        else:
            newest = int(self._sent_k.max())
            t = self._sent[newest % SENT_RING] - (newest - k) * self.h
        lat = now - float(t)
        self.latency(lat)
        return lat

    def latency(self, seconds: float) -> None:
        """A command arrived ``seconds`` after the state it answers was published."""
        self._lat.append(seconds)
        self._lat_hist[min(max(int(seconds * 1e6), 0), HIST_BINS)] += 1
        if seconds > self._lat_max:
            self._lat_max = seconds

    def live(self) -> dict[str, float]:
        """The figures of :meth:`report`, from running sums and 1-us histograms.

        Percentiles are the upper edge of the 1 us bin that holds them (capped at
        ``HIST_BINS`` us); max, mean, std and the fit are exact.  Cheap at any run length:
        this is what the live ``/diagnostics`` show; the summary uses :meth:`report`.
        """
        n = self.n_steps - 1
        s = self._sums
        nan = math.nan
        fit = nan
        if n > 1:  # least squares of x_k = t_k - t_0 on k = 0..n, from the running sums
            m = n + 1.0
            sk, skk = n * m / 2.0, n * m * (2.0 * n + 1.0) / 6.0
            fit = (m * s[3] - sk * s[2]) / (m * skk - sk * sk)
        mean = s[0] / n if n > 0 else nan
        var = max(s[1] / n - mean * mean, 0.0) if n > 0 else nan
        out: dict[str, float] = {
            'period_mean_s': mean,
            'period_fit_s': fit,
            'period_std_s': math.sqrt(var) if n > 0 else nan,
            'late_steps': float(self._late),
        }
        for name, hist, top in (
            ('jitter', self._jit_hist, self._jit_max),
            ('latency', self._lat_hist, self._lat_max),
        ):
            cum = np.cumsum(hist)
            total = int(cum[-1])
            for q in (50.0, 99.0):
                if total == 0:
                    out[f'{name}_p{q:.0f}_s'] = nan
                    continue
                rank = int(np.searchsorted(cum, math.ceil(q / 100.0 * total)))
                out[f'{name}_p{q:.0f}_s'] = min((rank + 1) * 1e-6, top)
            out[f'{name}_max_s'] = top if total else nan
        return out

    def save(self, path: Path) -> None:
        """Write ``step_s`` (perf_counter time of each step), ``lateness_s`` (how long after
        its deadline each step ran) and ``latency_s`` to ``path``."""
        np.savez(
            path,
            step_s=self._t.array(),
            lateness_s=self._behind.array(),
            latency_s=self._lat.array(),
        )

    def report(self) -> dict[str, float]:
        """Figures for diagnostics and the summary (periods and latencies in [s]).

        Exact: reads every step time and latency back (:meth:`SpillLog.array`, 16 B per
        step of RAM while it runs); the result is kept until a step or latency is added, so
        the repeated end-of-run reports cost nothing.  After :meth:`close`: the last report.
        """
        counts = (len(self._t), len(self._lat))
        if self._final is not None and self._final[:2] == counts:
            return dict(self._final[2])
        t = self._t.array()
        per = np.diff(t) if t.size > 1 else np.empty(0)
        jit = np.abs(per - self.h)
        fit = math.nan
        if t.size > 2:  # least-squares slope of the step times against k: the achieved period
            k = np.arange(t.size, dtype=np.float64)
            fit = float(np.polyfit(k, t - t[0], 1)[0])
        out: dict[str, float] = {
            'period_mean_s': float(np.mean(per)) if per.size else math.nan,
            'period_fit_s': fit,
            'period_std_s': float(np.std(per)) if per.size else math.nan,
            'late_steps': float(self._late),
        }
        for q, v in percentiles(jit).items():
            out[f'jitter_{q}_s'] = v
        del t, per, jit
        for q, v in percentiles(self._lat.array()).items():
            out[f'latency_{q}_s'] = v
        self._final = (*counts, out)
        return dict(out)

    def close(self) -> None:
        """Keep the final :meth:`report`, then delete the temporary files (idempotent).

        Afterwards :meth:`report` and :meth:`live` still answer; nothing can be added or
        saved.
        """
        if not self._t.closed:
            self.report()
        self._t.close()
        self._behind.close()
        self._lat.close()


class FlowGate:
    """Lockstep flow control: the plant holds a sample while a reader lags too far behind.

    Readers off the critical path (monitor, recorder) report their progress on a latched
    ``std_msgs/UInt64`` topic, either as a *count* of table states received (the recorder:
    the publication sequence number of the newest state it recorded) or as the *stamp* [ns]
    of the newest sample handled (the monitor).  The plant publishes the next state only while
    every reporting reader is at most ``window`` samples behind, so no reader ever loses a
    sample from a publisher history of depth ``> window``.

    A report is rejected (:meth:`report` returns the reason, the plant counts it as
    ``rejected.progress_<reason>``) when it is

    * ``past``: lower than the highest report accepted from that topic (progress never goes
      backwards; the highest is kept when a reader is forgotten, so a stale or forged low
      report cannot bring a reader back and hold the plant);
    * ``future``: beyond what the plant has published (a count above the states published,
      a stamp above the newest published state's): a reader cannot be ahead of the plant.

    Parameters
    ----------
    window : int
        Largest lag allowed [samples].
    h_ns : int
        Sample period [ns] (to turn stamp progress into samples).
    """

    def __init__(self, window: int, h_ns: int) -> None:
        self.window = window
        self.h_ns = h_ns
        self.kinds: dict[str, str] = {}
        self.progress: dict[str, int] = {}
        """Readers waited for: topic -> its latest accepted report."""
        self.best: dict[str, int] = {}
        """Highest report accepted per topic (kept when the reader is forgotten)."""
        self.moved: dict[str, float] = {}
        """Wall time [s] of the last report that moved a reader forward (or brought it back)."""

    def watch(self, topic: str, kind: str) -> None:
        """Take progress reports of kind ``'count'`` or ``'stamp'`` from ``topic``."""
        if kind not in ('count', 'stamp'):
            msg = f'progress kind {kind!r} is not one of count, stamp'
            raise ValueError(msg)
        self.kinds[topic] = kind

    def report(self, topic: str, value: int, published: int, newest: int, now: float) -> str:
        """A progress report arrived: ``''`` if accepted, else ``'past'`` or ``'future'``.

        Parameters
        ----------
        topic : str
            The watched topic it came on.
        value : int
            The report (a count, or a stamp [ns]).
        published : int
            States published so far.
        newest : int
            Stamp of the newest published state [ns] (-1: none yet).
        now : float
            Wall time [s] (perf_counter) of its arrival.

        Notes
        -----
        A report equal to the highest one is accepted but moves nothing; it does not bring
        a forgotten reader back (a dead reader's latched report, delivered again, must not).
        """
        v = int(value)
        if v > (published if self.kinds[topic] == 'count' else newest):
            return 'future'
        best = self.best.get(topic, -1)
        if v < best:
            return 'past'
        if v > best:
            self.best[topic] = v
            self.moved[topic] = now
            self.progress[topic] = v
        elif topic in self.progress:
            self.progress[topic] = v
        return ''

    def forget(self, topic: str) -> None:
        """Stop waiting for ``topic`` (its reader is gone or stuck) until it moves again."""
        self.progress.pop(topic, None)

    def lag(self, published: int, stamp: int) -> tuple[int, str]:
        """Largest lag [samples] (and its topic) before publishing the sample ``stamp``.

        ``published`` is the number of states published so far.
        """
        worst, who = 0, ''
        for topic, v in self.progress.items():
            lag = self._lag(topic, v, published, stamp)
            if lag > worst:
                worst, who = lag, topic
        return worst, who

    def _lag(self, topic: str, v: int, published: int, stamp: int) -> int:
        if self.kinds[topic] == 'count':
            return published - v
        return (stamp - v) // self.h_ns - 1

    def blocked(self, published: int, stamp: int) -> bool:
        """Whether the next sample must wait."""
        return bool(self.progress) and self.lag(published, stamp)[0] > self.window

    def silent(self, published: int, stamp: int, now: float, quiet: float) -> list[str]:
        """Readers that block the next sample and have not moved for ``quiet`` [s] (wall).

        While the plant holds, a live reader works through its backlog and reports progress
        (the recorder every ``PROGRESS_EVERY`` samples, the monitor after every batch); one
        that reports nothing for ``quiet`` seconds is dead or frozen.
        """
        return [
            t
            for t, v in self.progress.items()
            if self._lag(t, v, published, stamp) > self.window
            and now - self.moved.get(t, -math.inf) >= quiet
        ]
