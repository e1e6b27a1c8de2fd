"""Offline checks of a recorded run: re-derive what the loop did and compare with the theory.

Each check gives ``pass``, ``fail`` or ``skip`` with a one-line reason and its figures.
Times in reasons and figures are relative to the first sample (a real-time bag is stamped
with the wall clock).

``integrity`` tells "not recorded" (a message a writer published that the bag lacks: a hole
in a topic, a recorder sequence gap) from "not answered in time": in lockstep every table
state is answered, so every topic needs one message per sample; in real time (custom data
``servo_ros.mode: realtime``) the controller answers the newest state only and skips those
it is late for -- expected, reported by ``real time`` as a figure (with the plant's missed
steps), a failure only when the plant's own criterion (its watchdog: ERROR) failed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.params import Allocation
from servo_ros.core.rounding import EPS, ETA
from servo_ros.core.simulate import ARCSEC, SETTLE_BAND, settle_time
from servo_ros.core.verdict import tracking_verdict
from servo_ros.interface import DIAGNOSTICS, TRACKING, status_node
from servo_ros.offline.aligned import AlignedRun, align
from servo_ros.offline.record import TOPICS, RunRecord

__all__ = ['Check', 'CheckReport', 'check_aligned', 'run_checks', 'statuses_of']

Verdict = Literal['pass', 'fail', 'skip']
F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

V_ROUNDING = 2.0
"""V recomputed against V published: two binary64 evaluations of the same quadratic form
``x^T P x`` from the same floats (the monitor's and this check's), each within
``(n^2 + 2) eps |x|^T |P| |x| + 2 n^2 eta`` of the exact value (:mod:`servo_ros.core.rounding`),
and ``|x|^T |P| |x| <= k_P V`` with ``k_P = || |P| ||_2 / lambda_min(P)``: they may differ by
twice that (:func:`v_rounding`)."""
RECORDER = 'recorder'
PLANT = 'plant'
MONITOR = 'monitor'
LOOP_TOPICS = frozenset(
    TOPICS[r] for r in ('state', 'command', 'controller', 'reference', 'lyapunov', 'clock')
)
"""Topics whose recorder sequence gaps fail the integrity check (the per-sample ones)."""


@dataclass(frozen=True)
class Check:
    """One check result."""

    name: str
    verdict: Verdict
    reason: str
    figures: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class CheckReport:
    """All checks of one bag."""

    bag: str
    scenario: str
    steps: int
    checks: tuple[Check, ...]
    warnings: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        """No check failed."""
        return all(c.verdict != 'fail' for c in self.checks)

    def to_dict(self) -> dict[str, object]:
        """JSON form."""
        return {
            'bag': self.bag,
            'scenario': self.scenario,
            'steps': self.steps,
            'passed': self.passed,
            'checks': [asdict(c) for c in self.checks],
            'warnings': list(self.warnings),
        }


def statuses_of(rec: RunRecord, node: str) -> list[dict[str, object]]:
    """Every recorded ``/diagnostics`` status of the loop's ``node``, in recording order.

    ``/diagnostics`` is shared by every loop of the domain: only the statuses of the nodes in
    the bag's namespace (custom data ``servo_ros.namespace``) count
    (:func:`servo_ros.interface.status_node`).
    """
    ns = rec.custom_data.get('servo_ros.namespace', '/')
    return [
        st for _, sts in rec.diagnostics for st in sts if status_node(str(st['name']), ns) == node
    ]


def v_rounding(p: F64, v: F64) -> F64:
    """Bound of the rounding error of one binary64 evaluation of ``V = x^T P x`` [-].

    ``(n^2 + 2) eps k_P |V| + 2 n^2 eta (1 + |V|)`` with ``k_P = || |P| ||_2 / lambda_min(P)``,
    which bounds ``|x|^T |P| |x|`` by ``k_P V`` (the bound of
    :func:`servo_ros.core.rounding.dvdt_rounding_bound` with ``f = x``).
    """
    n = p.shape[0]
    k_p = float(np.linalg.norm(np.abs(p), 2) / np.min(np.linalg.eigvalsh(p)))
    av = np.abs(v)
    out: F64 = (n * n + 2) * EPS * k_p * av + 2 * n * n * ETA * (1.0 + av)
    return out


def _recorder_gaps(rec: RunRecord) -> dict[str, int]:
    """Messages published but never recorded, per topic: the ``sequence_gaps.<topic>`` of
    the recorder's last status in the bag (publication sequence numbers, followed per
    writer by the recorder; empty if the bag has no recorder status)."""
    mine = statuses_of(rec, RECORDER)
    values = mine[-1]['values'] if mine else {}
    assert isinstance(values, dict)
    out: dict[str, int] = {}
    for k, v in values.items():
        if str(k).startswith('sequence_gaps.'):
            try:
                out[str(k).removeprefix('sequence_gaps.')] = int(v)
            except ValueError:
                continue
    return out


def _coverage(
    base: I64, stamps: dict[str, I64]
) -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
    """Holes inside, missing at the end and at the start of each topic, against ``base``."""
    holes: dict[str, int] = {}
    tails: dict[str, int] = {}
    heads: dict[str, int] = {}
    for role, s_ in stamps.items():
        if s_.size == 0 or base.size == 0:
            continue
        inside = base[(base >= s_.min()) & (base <= s_.max())]
        holes[role] = int(np.count_nonzero(~np.isin(inside, s_)))
        tails[role] = int(np.count_nonzero(base > s_.max()))
        heads[role] = int(np.count_nonzero(base < s_.min()))
    return holes, tails, heads


@dataclass(frozen=True)
class _Coverage:
    """What :func:`_integrity` judges: the figures of the row and the counts it needs."""

    figures: dict[str, object]
    reordered: int
    missing: int
    off_grid: int
    holes: dict[str, int]
    heads: dict[str, int]
    tails: dict[str, int]
    lost: dict[str, int]


def _coverage_of(rec: RunRecord, h_ns: int) -> _Coverage:
    """The samples on the grid, and each topic's holes, late start and early end.

    Lockstep: every state is answered, so every topic has one message per sample.  Real
    time: the controller answers the newest state only and skips those it is late for
    (missed steps, see :func:`_realtime`); the answers are checked against each other --
    a command and a V for every controller state, a controller state for every command --
    and against the recorder's publication sequence numbers (:func:`_recorder_gaps`).
    """
    st = rec.stamps
    d = np.diff(st)
    back = int(np.count_nonzero(d <= 0))
    gaps = int(np.sum(np.maximum(d[d > 0] // h_ns - 1, 0))) if d.size else 0
    off_grid = int(np.count_nonzero((d > 0) & (d % h_ns != 0)))
    realtime = rec.custom_data.get('servo_ros.mode') == 'realtime'
    counts = {role: int(js.stamp_ns.size) for role, js in rec.topics.items()}
    counts['clock'] = int(rec.clock_ns.size)
    stamps = {role: js.stamp_ns for role, js in rec.topics.items() if role != 'state'}
    stamps['clock'] = rec.clock_ns
    answers = ('command', 'controller', 'lyapunov')
    holes, tails, heads = _coverage(st, {k: v for k, v in stamps.items() if k not in answers})
    unanswered = 0
    if realtime:  # the answers against each other (skipped states are no holes)
        base = {'command': 'controller', 'controller': 'command', 'lyapunov': 'controller'}
        for role, of in base.items():
            if role in stamps and of in stamps:
                hl, tl, hd = _coverage(np.unique(stamps[of]), {role: stamps[role]})
                holes.update(hl)
                tails.update(tl)
                heads.update(hd)
        got = [stamps[r] for r in ('command', 'controller') if r in stamps]
        if got:
            unanswered = int(np.count_nonzero(~np.isin(st, np.concatenate(got))))
    else:
        h2, t2, d2 = _coverage(st, {k: v for k, v in stamps.items() if k in answers})
        holes.update(h2)
        tails.update(t2)
        heads.update(d2)
    seq = _recorder_gaps(rec)
    figs: dict[str, object] = {
        'samples': int(st.size),
        'reordered': back,
        'missing_samples': gaps,
        'off_grid': off_grid,
        'counts': counts,
        'holes': holes,
        'short_at_end': tails,
        'recovered': any(rec.bag.glob('*.truncated')),
        'mode': 'realtime' if realtime else 'lockstep',
        'unanswered': unanswered,
        'sequence_gaps': seq,
    }
    lost = {t: v for t, v in seq.items() if v and t in LOOP_TOPICS}
    return _Coverage(figs, back, gaps, off_grid, holes, heads, tails, lost)


def _integrity(rec: RunRecord, h_ns: int) -> Check:
    """Nothing lost between the writers and the bag (:func:`_coverage_of`)."""
    cov = _coverage_of(rec, h_ns)
    figs = cov.figures
    back, gaps, off_grid = cov.reordered, cov.missing, cov.off_grid
    holes, heads, tails, lost = cov.holes, cov.heads, cov.tails, cov.lost
    n, unanswered = int(rec.stamps.size), figs['unanswered']
    recovered, realtime = bool(figs['recovered']), figs['mode'] == 'realtime'
    if back or gaps or off_grid:
        return Check(
            'integrity',
            'fail',
            f'{gaps} missing samples, {back} out of order, {off_grid} off the {h_ns} ns grid',
            figs,
        )
    bad_holes = {k: v for k, v in holes.items() if v}
    if bad_holes:
        return Check(
            'integrity',
            'fail',
            'samples missing inside the run: '
            + ', '.join(f'{k} {v}' for k, v in bad_holes.items()),
            figs,
        )
    if lost:
        return Check(
            'integrity',
            'fail',
            'published but not recorded (recorder sequence gaps): '
            + ', '.join(f'{k} {v}' for k, v in lost.items()),
            figs,
        )
    late = {k: v for k, v in heads.items() if v and k != 'reference'}
    if late and not realtime:
        return Check(
            'integrity',
            'fail',
            'topics start after the first sample: '
            + ', '.join(f'{k} misses the first {v}' for k, v in late.items()),
            figs,
        )
    short = {k: v for k, v in tails.items() if v > 1 and k != 'reference'}
    if short and not recovered:
        return Check(
            'integrity',
            'fail',
            f'topics end before the last of {n} samples: '
            + ', '.join(f'{k} {v} short' for k, v in short.items()),
            figs,
        )
    note = (
        (
            '; recovered bag: at the cut '
            + ', '.join(f'{k} ends {v} samples early' for k, v in short.items())
        )
        if short
        else ''
    )
    if realtime:
        return Check(
            'integrity',
            'pass',
            f'{n} samples, consecutive on the {h_ns} ns grid; every answer recorded with '
            f'its command, state and V ({unanswered} states not answered: see real time)'
            f'{note}',
            figs,
        )
    return Check(
        'integrity',
        'pass',
        f'{n} samples, consecutive on the {h_ns} ns grid; '
        f'every topic has one message per sample{note}',
        figs,
    )


def _plant_status(rec: RunRecord) -> tuple[dict[str, int], list[str], int]:
    """The plant's counters in the bag, its distinct ERROR messages and its status count.

    Counters (``count.<name>`` key values) only grow, so each is the largest value any
    recorded plant status carries: a late-joining recorder that missed the ERROR status of a
    watchdog trip still has ``count.watchdog_trips`` from every later status.
    """
    counters: dict[str, int] = {}
    errors: dict[str, None] = {}
    mine = statuses_of(rec, PLANT)
    for st in mine:
        v = st['values']
        assert isinstance(v, dict)
        for k, x in v.items():
            if str(k).startswith('count.'):
                try:
                    n = int(str(x))
                except ValueError:
                    continue
                key = str(k).removeprefix('count.')
                counters[key] = max(counters.get(key, n), n)
        if st['level'] == 2:
            errors[str(st['message'])] = None
    return counters, list(errors), len(mine)


def _watchdog(rec: RunRecord) -> Check:
    """The plant's own fault criterion in every mode: no watchdog trip, no ERROR status."""
    counters, errors, n = _plant_status(rec)
    trips = counters.get('watchdog_trips', 0)
    figs: dict[str, object] = {
        'plant_statuses': n,
        'watchdog_trips': trips,
        'plant_errors': errors,
    }
    if trips:
        text = f'the plant tripped its watchdog {trips} time(s) (count.watchdog_trips)'
        if errors:
            text += f'; plant ERROR: {errors[0]}'
        return Check('plant watchdog', 'fail', text, figs)
    if errors:
        return Check('plant watchdog', 'fail', f'plant ERROR: {errors[0]}', figs)
    if n == 0:
        return Check('plant watchdog', 'skip', f'no plant status recorded ({DIAGNOSTICS})', figs)
    return Check(
        'plant watchdog',
        'pass',
        f'no watchdog trip and no plant ERROR in {n} recorded plant statuses',
        figs,
    )


def _realtime(rec: RunRecord, integrity: Check) -> Check:
    """Real time: how many states went unanswered (missed steps); the plant's own criterion
    (its watchdog) is the ``plant watchdog`` check."""
    if integrity.figures.get('mode') != 'realtime':
        return Check('real time', 'skip', 'lockstep: every state is answered (see integrity)')
    n = int(rec.stamps.size)
    un = int(integrity.figures.get('unanswered', 0))  # type: ignore[call-overload]
    counters, _, _ = _plant_status(rec)
    missed = counters.get('missed_steps')
    figs: dict[str, object] = {
        'states': n,
        'answered': n - un,
        'unanswered': un,
        'unanswered_fraction': un / n if n else math.nan,
        'missed_steps': missed,
    }
    text = f'{n - un} of {n} states answered ({un} skipped'
    text += f', the plant reported {missed} missed steps)' if missed is not None else ')'
    if n and un == n:
        return Check('real time', 'fail', f'{text}: no state was answered', figs)
    return Check('real time', 'pass', f'{text}; the plant watchdog is judged below', figs)


def run_checks(rec: RunRecord, *, scenario: str | None = None) -> CheckReport:
    """Run every check on a decoded bag (judged against ``scenario`` if given)."""
    return check_aligned(align(rec, scenario=scenario), scenario=scenario)


def check_aligned(run: AlignedRun, *, scenario: str | None = None) -> CheckReport:
    """Run every check on an aligned run; ``scenario``: the one asked for, if any."""
    rec = run.rec
    h_ns = round(run.loop.sample_period * 1e9)
    integrity = _integrity(rec, h_ns)
    checks = [
        integrity,
        _realtime(rec, integrity),
        _watchdog(rec),
        _v_recomputed(run),
        _v_decreases(run),
        _settling(run),
        _saturation_order(run),
        _tracking(run),
        _monitor_alarms(rec),
    ]
    warnings: list[str] = []
    recorded = rec.custom_data.get('servo_ros.scenario', '')
    if scenario is not None and recorded and recorded != scenario:
        warnings.append(
            f'judged against scenario {scenario!r}, but the bag was recorded as {recorded!r} '
            '(without --scenario check uses the recorded loop)'
        )
    return CheckReport(
        bag=str(rec.bag),
        scenario=run.scenario,
        steps=int(run.theta.size),
        checks=tuple(checks),
        warnings=tuple(warnings),
    )


def _v_recomputed(run: AlignedRun) -> Check:
    """V from the recorded states against the monitor's, within the rounding bound."""
    v_rec, v_pub = run.v_recomputed, run.v_published
    if v_rec is None or v_pub is None:
        return Check('V recomputed', 'skip', 'controller state or monitor not recorded')
    ok = np.isfinite(v_rec) & np.isfinite(v_pub)
    diff = np.abs(v_rec[ok] - v_pub[ok])
    excess = diff / (V_ROUNDING * v_rounding(run.lyap.P, v_pub[ok]))
    worst = float(np.max(excess)) if excess.size else math.nan
    rel = float(np.max(diff / np.maximum(np.abs(v_pub[ok]), 1e-300))) if diff.size else math.nan
    figs: dict[str, object] = {
        'compared': int(np.count_nonzero(ok)),
        'max_rel_diff': rel,
        'max_diff_over_rounding_bound': worst,
    }
    if not excess.size:
        return Check('V recomputed', 'fail', 'no sample with a finite V', figs)
    if worst <= 1.0:
        text = (
            f'{int(ok.sum())} samples agree with the monitor to {rel:.2g} relative '
            f'({worst:.2g} of the rounding bound)'
        )
        return Check('V recomputed', 'pass', text, figs)
    k = int(np.argmax(excess))
    text = (
        f'recomputed V differs from the monitor by {rel:.3g} relative, '
        f'{worst:.3g} x the rounding bound (first worst at t = '
        f'{run.t[np.nonzero(ok)[0][k]]:.4f} s)'
    )
    return Check('V recomputed', 'fail', text, figs)


def _v_decreases(run: AlignedRun) -> Check:
    """V never grows inside the certified region (a theorem for regulation only)."""
    v_pub, c_star = run.v_published, run.c_star
    v = run.v_recomputed if run.v_recomputed is not None and v_pub is not None else v_pub
    if v is None or v_pub is None or c_star is None:
        return Check('V decreases', 'skip', 'no V or c* recorded')
    if run.moving:
        why = 'moving reference: the certificate is for regulation to a constant reference'
        return Check('V decreases', 'skip', why)
    v = np.where(np.isfinite(v_pub), v, np.nan)  # the samples the monitor judged
    inside = (v[:-1] <= c_star) & np.isfinite(v[:-1]) & np.isfinite(v[1:])
    dv = v[1:] - v[:-1]
    # both sampled V are computed in binary64: each within v_rounding of its exact value
    tol = v_rounding(run.lyap.P, v[:-1]) + v_rounding(run.lyap.P, v[1:])
    bad = inside & (dv > tol)
    figs: dict[str, object] = {
        'c_star': c_star,
        'samples_inside': int(inside.sum()),
        'increases': int(bad.sum()),
        'max_increase': float(np.max(dv[inside])) if inside.any() else None,
    }
    if not inside.any():
        why = f'the state never entered V <= c* = {c_star:.4g}'
        return Check('V decreases', 'skip', why, figs)
    if bad.any():
        k = int(np.nonzero(bad)[0][0])
        why = f'V grew by {dv[k]:.3g} at t = {run.t[k]:.4f} s inside the certified region'
        return Check('V decreases', 'fail', why, figs)
    why = f'V never grew in {int(inside.sum())} samples inside the certified region'
    return Check('V decreases', 'pass', why, figs)


def _settling(run: AlignedRun) -> Check:
    """Within the 1 arcsec band from some time on (regulation runs)."""
    err = run.error
    st = settle_time(run.t, err)
    figs: dict[str, object] = {
        'settle_time_s': st,
        'band_arcsec': SETTLE_BAND / ARCSEC,
        'final_error_arcsec': float(err[-1] / ARCSEC),
    }
    if run.moving:
        return Check('settling', 'skip', 'moving reference: see the tracking check', figs)
    if st is None:
        why = f'did not settle within 1 arcsec: final error {err[-1] / ARCSEC:.4g} arcsec'
        return Check('settling', 'fail', why, figs)
    return Check('settling', 'pass', f'settled within 1 arcsec at {st:.4f} s', figs)


def _saturation_order(run: AlignedRun) -> Check:
    """Wang 1979's allocation: the integral stage saturates, the signal amplifier never."""
    amp = run.col('controller', 'amp_saturated')
    integ = run.col('controller', 'integral_clamped')
    loop = run.loop
    lin_range = loop.amplifier.limit / loop.effective_kg
    e0 = float(abs(run.error[0]))
    if amp is None or integ is None:
        return Check('saturation order', 'skip', 'controller state not recorded')
    n_amp = int(np.nansum(amp > 0.5))
    n_int = int(np.nansum(integ > 0.5))
    figs: dict[str, object] = {
        'allocation': loop.allocation.value,
        'amplifier_samples': n_amp,
        'integral_samples': n_int,
        'initial_error_rad': e0,
        'amplifier_linear_range_rad': lin_range,
    }
    if e0 >= lin_range and loop.allocation is Allocation.INTEGRAL_FIRST:
        why = 'switch-on error beyond the amplifier linear range'
        return Check('saturation order', 'skip', why, figs)
    if n_amp == 0 and n_int > 0:
        why = f'integral stage saturated ({n_int} samples), amplifier never'
        return Check('saturation order', 'pass', why, figs)
    if n_amp > 0:
        first = int(np.argmax(amp > 0.5))
        why = (
            f'the signal amplifier saturated ({n_amp} samples, first at t = '
            f'{run.t[first]:.4f} s): {loop.allocation.value} allocation loses the Wang 1979 '
            'ordering'
        )
        return Check('saturation order', 'fail', why, figs)
    return Check('saturation order', 'skip', 'nothing saturated', figs)


def _monitor_alarms(rec: RunRecord) -> Check:
    """The monitor raised no ERROR (a Lyapunov alarm) on ``/diagnostics``."""
    mon = list(
        dict.fromkeys(
            f'{st["name"]}: {st["message"]}'
            for st in statuses_of(rec, MONITOR)
            if st['level'] == 2
        )
    )
    return Check(
        'monitor alarms',
        'fail' if mon else 'pass',
        '; '.join(mon) if mon else 'the monitor raised no ERROR',
        {'alarms': rec.alarms(), 'monitor_alarms': mon},
    )


def _tracking(run: AlignedRun) -> Check:
    """The Han 1999 bound over the last interval ``l``, with the start-up transient's
    allowance (:func:`servo_ros.core.verdict.tracking_verdict`)."""
    fig = run.rec.tracking
    if not run.moving:
        return Check('tracking', 'skip', 'reference holds still')
    if fig is None:
        return Check('tracking', 'skip', f'no Han 1999 figures recorded (/{TRACKING})')

    def num(key: str) -> float:
        try:
            return float(fig.get(key, 'nan'))
        except ValueError:
            return math.nan

    l = num('l')
    bound = num('predicted_max_error')
    if not math.isfinite(l) or not math.isfinite(bound):
        return Check('tracking', 'skip', 'Han 1999 figures incomplete', dict(fig))
    v = tracking_verdict(run.loop, run.error, bound, l)
    figs: dict[str, object] = {
        'nu': fig.get('nu'),
        'omega_s': fig.get('omega_s'),
        'predicted_max_error_rad': bound,
        'window_s': l,
    }
    if v is None:
        return Check('tracking', 'skip', f'the run is shorter than one interval l = {l:g} s', figs)
    figs.update(
        measured_max_error_rad=v.measured, transient_allowance_rad=v.allowance, window_s=v.window_s
    )
    if v.allowance > bound:
        return Check(
            'tracking',
            'skip',
            f'run too short: the start-up transient left in the last {v.window_s:g} s '
            f'(up to {v.allowance / ARCSEC:.3g} arcsec) exceeds the bound itself',
            figs,
        )
    return Check('tracking', 'pass' if v.ok else 'fail', v.reason, figs)
