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
import yaml
from numpy.typing import NDArray

from servo_ros.core.certify import PMethod, loop_lyapunov
from servo_ros.core.config import load_scenario, loop_params
from servo_ros.core.loop import X2_SCALE
from servo_ros.core.params import Allocation, LoopParams
from servo_ros.core.rounding import EPS, ETA
from servo_ros.core.schema import spec
from servo_ros.core.simulate import ARCSEC, SETTLE_BAND, settle_time
from servo_ros.core.verdict import moving, tracking_verdict
from servo_ros.errors import BagFormatError, ConfigError
from servo_ros.interface import status_node
from servo_ros.offline.record import TOPICS, RunRecord

__all__ = ['Check', 'CheckReport', 'loop_of', 'run_checks']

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


def loop_of(rec: RunRecord, *, scenario: str | None = None) -> tuple[LoopParams, str]:
    """The loop that produced ``rec``: recorded parameters, else the recorded scenario."""
    raw = rec.custom_data.get('servo_ros.loop')
    name = scenario or rec.custom_data.get('servo_ros.scenario', '')
    if raw and scenario is None:
        values = yaml.safe_load(raw)
        if not isinstance(values, dict):
            msg = f'{rec.bag}: custom_data servo_ros.loop is not a parameter mapping'
            raise BagFormatError(msg)
        full = {p: spec(p).default for p in values}
        full.update(values)
        base = dict(load_scenario('default').values['controller'])
        base.update(full)
        return loop_params(base), name or 'recorded'
    if not name:
        msg = f'{rec.bag}: the bag names no scenario; pass --scenario'
        raise ConfigError(msg)
    return load_scenario(name).loop, name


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


def _col(rec: RunRecord, role: str, name: str) -> F64 | None:
    js = rec.topics.get(role)
    if js is None or name not in js.names:
        return None
    vals, found = rec.aligned(role)
    out: F64 = np.where(found, vals[:, js.names.index(name)], np.nan)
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


def _integrity(rec: RunRecord, h_ns: int) -> Check:
    """Nothing lost between the writers and the bag.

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
    n = int(st.size)
    recovered = any(rec.bag.glob('*.truncated'))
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
    lost = {t: v for t, v in seq.items() if v and t in LOOP_TOPICS}
    figs: dict[str, object] = {
        'samples': n,
        'reordered': back,
        'missing_samples': gaps,
        'off_grid': off_grid,
        'counts': counts,
        'holes': holes,
        'short_at_end': tails,
        'recovered': recovered,
        'mode': 'realtime' if realtime else 'lockstep',
        'unanswered': unanswered,
        'sequence_gaps': seq,
    }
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
        return Check('plant watchdog', 'skip', 'no plant status recorded (/diagnostics)', figs)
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
    """Run every check on a decoded bag."""
    loop, name = loop_of(rec, scenario=scenario)
    h_ns = round(loop.sample_period * 1e9)
    checks = [_integrity(rec, h_ns)]
    checks.append(_realtime(rec, checks[0]))
    checks.append(_watchdog(rec))
    t = (rec.stamps - (rec.stamps[0] if rec.stamps.size else 0)).astype(np.float64) * 1e-9
    js = rec.topics['state']
    theta = js.column('table', 'position')
    omega = js.column('table', 'velocity')
    ref = _col(rec, 'reference', 'table')
    ref_vals, ref_found = rec.aligned('reference', 'velocity')
    theta_ref = np.where(np.isnan(ref), 0.0, ref) if ref is not None else np.zeros_like(theta)
    omega_ref = np.where(ref_found, ref_vals[:, 0], 0.0) if ref_vals.size else 0.0 * theta
    err = theta - theta_ref
    # V recomputed from the recorded states
    lyap = loop_lyapunov(loop, PMethod.EQ26)
    nl = loop.derivative.n_states
    cols = [_col(rec, 'controller', 'u_c')] + [
        _col(rec, 'controller', f'q{i + 1}') for i in range(nl)
    ]
    v_pub = _col(rec, 'lyapunov', 'V')
    c_pub = _col(rec, 'lyapunov', 'c_star')
    if any(c is None for c in cols) or v_pub is None:
        checks.append(Check('V recomputed', 'skip', 'controller state or monitor not recorded'))
        v_rec = None
    else:
        X = np.empty((theta.size, 3 + nl))
        X[:, 0] = loop.effective_kg * err
        X[:, 1] = X2_SCALE * (omega - omega_ref)
        for i, c in enumerate(cols):
            assert c is not None
            X[:, 2 + i] = c
        ok = np.all(np.isfinite(X), axis=1) & np.isfinite(v_pub)
        v_rec = np.full(theta.size, np.nan)
        v_rec[ok] = lyap.V(X[ok])
        diff = np.abs(v_rec[ok] - v_pub[ok])
        tol = V_ROUNDING * v_rounding(lyap.P, v_pub[ok])
        excess = diff / tol
        worst = float(np.max(excess)) if excess.size else math.nan
        denom = np.maximum(np.abs(v_pub[ok]), 1e-300)
        rel = float(np.max(diff / denom)) if diff.size else math.nan
        figs = {
            'compared': int(np.count_nonzero(ok)),
            'max_rel_diff': rel,
            'max_diff_over_rounding_bound': worst,
        }
        if excess.size and worst <= 1.0:
            checks.append(
                Check(
                    'V recomputed',
                    'pass',
                    f'{int(ok.sum())} samples agree with the monitor to {rel:.2g} relative '
                    f'({worst:.2g} of the rounding bound)',
                    figs,
                )
            )
        elif not excess.size:
            checks.append(Check('V recomputed', 'fail', 'no sample with a finite V', figs))
        else:
            k = int(np.argmax(excess))
            checks.append(
                Check(
                    'V recomputed',
                    'fail',
                    f'recomputed V differs from the monitor by {rel:.3g} relative, '
                    f'{worst:.3g} x the rounding bound (first worst at t = '
                    f'{t[np.nonzero(ok)[0][k]]:.4f} s)',
                    figs,
                )
            )
    tracking = ref is not None and moving(theta_ref)
    # V decreases inside the certified region (a theorem for regulation only)
    c_star = float(np.nanmax(c_pub)) if c_pub is not None and np.any(np.isfinite(c_pub)) else None
    v = v_rec if v_rec is not None else v_pub
    if v is None or c_star is None:
        checks.append(Check('V decreases', 'skip', 'no V or c* recorded'))
    elif tracking:
        checks.append(
            Check(
                'V decreases',
                'skip',
                'moving reference: the certificate is for regulation to a constant reference',
            )
        )
    else:
        inside = (v[:-1] <= c_star) & np.isfinite(v[:-1]) & np.isfinite(v[1:])
        dv = v[1:] - v[:-1]
        # both sampled V are computed in binary64: each within v_rounding of its exact value
        tol = v_rounding(lyap.P, v[:-1]) + v_rounding(lyap.P, v[1:])
        bad = inside & (dv > tol)
        figs = {
            'c_star': c_star,
            'samples_inside': int(inside.sum()),
            'increases': int(bad.sum()),
            'max_increase': float(np.max(dv[inside])) if inside.any() else None,
        }
        if not inside.any():
            checks.append(
                Check(
                    'V decreases', 'skip', f'the state never entered V <= c* = {c_star:.4g}', figs
                )
            )
        elif bad.any():
            k = int(np.nonzero(bad)[0][0])
            checks.append(
                Check(
                    'V decreases',
                    'fail',
                    f'V grew by {dv[k]:.3g} at t = {t[k]:.4f} s inside the certified region',
                    figs,
                )
            )
        else:
            checks.append(
                Check(
                    'V decreases',
                    'pass',
                    f'V never grew in {int(inside.sum())} samples inside the certified region',
                    figs,
                )
            )
    # settling
    st = settle_time(t, err)
    figs = {
        'settle_time_s': st,
        'band_arcsec': SETTLE_BAND / ARCSEC,
        'final_error_arcsec': float(err[-1] / ARCSEC),
    }
    if tracking:
        checks.append(Check('settling', 'skip', 'moving reference: see the tracking check', figs))
    elif st is None:
        checks.append(
            Check(
                'settling',
                'fail',
                f'did not settle within 1 arcsec: final error {err[-1] / ARCSEC:.4g} arcsec',
                figs,
            )
        )
    else:
        checks.append(Check('settling', 'pass', f'settled within 1 arcsec at {st:.4f} s', figs))
    # saturation order (seed 000)
    amp = _col(rec, 'controller', 'amp_saturated')
    integ = _col(rec, 'controller', 'integral_clamped')
    lin_range = loop.amplifier.limit / loop.effective_kg
    e0 = float(abs(err[0]))
    if amp is None or integ is None:
        checks.append(Check('saturation order', 'skip', 'controller state not recorded'))
    else:
        n_amp = int(np.nansum(amp > 0.5))
        n_int = int(np.nansum(integ > 0.5))
        figs = {
            'allocation': loop.allocation.value,
            'amplifier_samples': n_amp,
            'integral_samples': n_int,
            'initial_error_rad': e0,
            'amplifier_linear_range_rad': lin_range,
        }
        if e0 >= lin_range and loop.allocation is Allocation.INTEGRAL_FIRST:
            checks.append(
                Check(
                    'saturation order',
                    'skip',
                    'switch-on error beyond the amplifier linear range',
                    figs,
                )
            )
        elif n_amp == 0 and n_int > 0:
            checks.append(
                Check(
                    'saturation order',
                    'pass',
                    f'integral stage saturated ({n_int} samples), amplifier never',
                    figs,
                )
            )
        elif n_amp > 0:
            first_amp = int(np.argmax(amp > 0.5))
            checks.append(
                Check(
                    'saturation order',
                    'fail',
                    f'the signal amplifier saturated '
                    f'({n_amp} samples, first at t = {t[first_amp]:.4f} s): '
                    f'{loop.allocation.value} allocation loses the seed 000 '
                    'ordering',
                    figs,
                )
            )
        else:
            checks.append(Check('saturation order', 'skip', 'nothing saturated', figs))
    checks.append(_tracking(rec, loop, err, tracking))
    alarms = rec.alarms()
    mon = list(
        dict.fromkeys(
            f'{st["name"]}: {st["message"]}'
            for st in statuses_of(rec, MONITOR)
            if st['level'] == 2
        )
    )
    checks.append(
        Check(
            'monitor alarms',
            'fail' if mon else 'pass',
            '; '.join(mon) if mon else 'the monitor raised no ERROR',
            {'alarms': alarms, 'monitor_alarms': mon},
        )
    )
    warnings: list[str] = []
    recorded = rec.custom_data.get('servo_ros.scenario', '')
    if scenario is not None and recorded and recorded != scenario:
        warnings.append(
            f'judged against scenario {scenario!r}, but the bag was recorded as {recorded!r} '
            '(without --scenario check uses the recorded loop)'
        )
    return CheckReport(
        bag=str(rec.bag),
        scenario=name,
        steps=int(theta.size),
        checks=tuple(checks),
        warnings=tuple(warnings),
    )


def _tracking(rec: RunRecord, loop: LoopParams, err: F64, moving: bool) -> Check:
    """The seed 002 bound over the last interval ``l``, with the start-up transient's
    allowance (:func:`servo_ros.core.verdict.tracking_verdict`)."""
    fig = rec.tracking
    if not moving:
        return Check('tracking', 'skip', 'reference holds still')
    if fig is None:
        return Check('tracking', 'skip', 'no seed 002 figures recorded (/reference/tracking)')

    def num(key: str) -> float:
        try:
            return float(fig.get(key, 'nan'))
        except ValueError:
            return math.nan

    l = num('l')
    bound = num('predicted_max_error')
    if not math.isfinite(l) or not math.isfinite(bound):
        return Check('tracking', 'skip', 'seed 002 figures incomplete', dict(fig))
    v = tracking_verdict(loop, err, bound, l)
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
