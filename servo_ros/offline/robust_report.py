"""The robustness page of ``servo-ros report ROBUST.json``: histograms, margins, worst runs.

Reads what ``servo-ros robust --json`` printed and draws, with the figures of the bag report
(:mod:`~servo_ros.offline.report_plots`) and its page style
(:mod:`~servo_ros.offline.report_html`):

- the Monte Carlo figures' histograms, both allocations overlaid (``montecarlo.histograms``);
- the spread of each linear figure over the box's corners (``linear.corner_values``), with
  the nominal loop and the worst set the local search found;
- the worst trajectories: the scenario simulated again (:func:`~servo_ros.core.simulate.
  simulate`) at the worst set of each layer, beside the nominal loop.
"""

from __future__ import annotations

import datetime
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from servo_ros.core.config import load_scenario
from servo_ros.core.params import Allocation
from servo_ros.core.robust import set_loop
from servo_ros.core.robust_mc import METRICS
from servo_ros.core.simulate import ARCSEC, SETTLE_BAND, simulate
from servo_ros.core.uncertain import load_box
from servo_ros.errors import ConfigError
from servo_ros.offline.report import ReportFiles
from servo_ros.offline.report_html import CSS, escape, figure_html
from servo_ros.offline.report_plots import ReportFigure, new_figure, save_png

__all__ = ['WorstRun', 'load_robust', 'number', 'worst_runs', 'write_robust_report']

LINEAR_LABELS = {
    'phase_margin_deg': 'phase margin [deg]',
    'gain_margin_db': 'gain margin [dB]',
    'gain_reduction_margin_db': 'gain-reduction margin [dB]',
    'crossover_min_rad_s': 'crossover [rad/s]',
    'bandwidth_min_rad_s': 'bandwidth [rad/s]',
    'spectral_radius': 'spectral radius |z|max',
}
"""Linear figures drawn (the max variants share their corner values with the min ones)."""
WORST_KEYS = {
    'phase_margin_deg': 'worst_phase_margin_deg',
    'gain_margin_db': 'worst_gain_margin_db',
    'gain_reduction_margin_db': 'worst_gain_reduction_margin_db',
    'crossover_min_rad_s': 'crossover_min_rad_s',
    'bandwidth_min_rad_s': 'bandwidth_min_rad_s',
    'spectral_radius': 'worst_spectral_radius',
}
ALSO_WORST = {
    'crossover_min_rad_s': ('crossover_max_rad_s',),
    'bandwidth_min_rad_s': ('bandwidth_max_rad_s',),
}
"""Figures whose largest value is a worst case too."""
COLORS = {'integral_first': 'tab:blue', 'conventional': 'tab:orange'}


def number(v: object) -> float:
    """A number of the robust JSON as float: ``'inf'``/``'-inf'`` (how ``--json`` writes
    non-finite values) and ``None`` (NaN) included."""
    if v is None:
        return math.nan
    if isinstance(v, str):
        return float(v)  # 'inf', '-inf'
    if isinstance(v, int | float):
        return float(v)
    msg = f'not a number: {v!r}'
    raise ConfigError(msg)


def load_robust(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The JSON of ``servo-ros robust --json`` at ``path``.

    Raises
    ------
    ConfigError
        Not readable, not JSON, or not what ``servo-ros robust --json`` prints.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding='utf-8'))
    except OSError as exc:
        msg = f'{p}: cannot read it ({exc.strerror or exc})'
        raise ConfigError(msg) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        msg = f'{p}: not JSON ({exc}); expected the output of servo-ros robust --json'
        raise ConfigError(msg) from None
    need = ('scenario', 'allocation', 'box', 'linear')
    if not isinstance(data, dict) or any(k not in data for k in need):
        msg = f'{p}: not the output of servo-ros robust --json (it has no {", ".join(need)})'
        raise ConfigError(msg)
    return data


@dataclass(frozen=True)
class WorstRun:
    """A trajectory of the scenario at one parameter set.

    Attributes
    ----------
    label : str
        What set it is (``nominal``, ``worst settle time``, ...).
    allocation : str
        The gain allocation it ran with.
    t : ndarray
        Time [s].
    error_arcsec : ndarray
        ``|theta - theta_ref|`` [arcsec].
    values : dict
        The parameter set (``{}``: nominal).
    """

    label: str
    allocation: str
    t: np.ndarray
    error_arcsec: np.ndarray
    values: dict[str, float]


def _allocations(data: dict[str, Any], key: str) -> list[tuple[dict[str, Any], str]]:
    """``(figures, allocation)`` of layer ``key`` (``'montecarlo'``, ``'large'``): the
    configured allocation's, then the other's (kept under its name), if computed."""
    layer = data.get(key)
    if not isinstance(layer, dict):
        return []
    out = [(layer, str(layer.get('allocation', data['allocation'])))]
    out += [
        (v, str(v['allocation']))
        for v in layer.values()
        if isinstance(v, dict) and 'allocation' in v
    ]
    return out


def _sets(data: dict[str, Any]) -> list[tuple[str, str, dict[str, float]]]:
    """(label, allocation, set) of every worst set worth a trajectory, each once."""
    out: list[tuple[str, str, dict[str, float]]] = []
    layers = _allocations(data, 'montecarlo') + _allocations(data, 'large')
    seen: set[tuple[str, tuple[tuple[str, float], ...]]] = set()
    for layer, alloc in layers:
        picks = [
            ('worst settle time', layer.get('settle_time_s')),
            ('worst overshoot', layer.get('overshoot_pct')),
            ('first diverged', layer.get('diverged')),
            ('smallest c*/V(x0)', layer.get('min_cstar_over_v0')),
        ]
        for label, entry in picks:
            if not isinstance(entry, dict) or not isinstance(entry.get('worst_set'), dict):
                continue
            values = {k: float(v) for k, v in entry['worst_set'].items()}
            key = (alloc, tuple(sorted(values.items())))
            if key not in seen:
                seen.add(key)
                out.append((label, alloc, values))
    return out


def worst_runs(data: dict[str, Any]) -> list[WorstRun]:
    """The nominal loop of each allocation and the worst sets, simulated again.

    The scenario is loaded as the robust run loaded it (its name and ``params_files``), and
    the run length is the one the Monte Carlo used.
    """
    scn = load_scenario(str(data['scenario']), extra_files=data.get('params_files', ()))
    box = load_box(scn)
    duration = float(data.get('duration', scn.duration))
    allocs = [data['allocation']] + [
        a for k in ('montecarlo', 'large') for _, a in _allocations(data, k)
    ]
    todo: list[tuple[str, str, dict[str, float]]] = [
        ('nominal', a, {}) for a in dict.fromkeys(allocs) if a in COLORS
    ]
    runs = []
    for label, alloc, values in todo + _sets(data):
        loop, th0, om0 = set_loop(scn, box, values, Allocation(alloc))
        tr = simulate(loop, theta0=th0, omega0=om0, profile=scn.profile, duration=duration)
        with np.errstate(invalid='ignore', over='ignore'):
            err = np.abs(tr.theta - tr.theta_ref) / ARCSEC
        runs.append(WorstRun(label, alloc, tr.t, err, values))
    return runs


# -- figures --------------------------------------------------------------------------------
def _histograms(data: dict[str, Any], path: Path, dpi: int) -> ReportFigure | None:
    mc = data.get('montecarlo')
    if not isinstance(mc, dict) or 'histograms' not in mc:
        return None
    layers = [d for d, _ in _allocations(data, 'montecarlo') if 'histograms' in d]
    fig = new_figure(13.0, 7.0)
    axes = fig.subplots(2, 3).ravel()
    for ax, (name, text) in zip(axes, METRICS.items(), strict=True):
        notes = []
        for layer in layers:
            h = layer['histograms'][name]
            alloc = str(layer['allocation'])
            if h['counts']:
                edges = np.asarray(h['edges'])
                ax.stairs(h['counts'], edges, fill=True, alpha=0.45, color=COLORS.get(alloc))
                p95 = number(layer[name]['p95'])
                if math.isfinite(p95):
                    ax.axvline(p95, color=COLORS.get(alloc), lw=1, ls='--')
            if h['nonfinite']:
                notes.append(f'{alloc}: {h["nonfinite"]} not finite')
        ax.set_title(name + ('\n' + '; '.join(notes) if notes else ''), fontsize=9)
        ax.set_xlabel(text.split(' [')[-1].rstrip(']') if '[' in text else '')
        ax.set_ylabel('sets')
    for alloc, c in COLORS.items():
        if any(layer['allocation'] == alloc for layer in layers):
            axes[0].plot([], [], color=c, lw=6, alpha=0.45, label=alloc)
    axes[0].legend(fontsize=8)
    n = mc.get('computed', 0)
    save_png(fig, path, dpi)
    return ReportFigure(
        path,
        'Monte Carlo histograms',
        f'Each figure of the scenario over {n} sampled parameter sets per allocation, '
        f'{len(layers[0]["histograms"]["settle_time_s"]["counts"])} bins; dashed: p95. A '
        'run that never settles has no settle time (counted as not finite).',
    )


def _margins(data: dict[str, Any], path: Path, dpi: int) -> ReportFigure | None:
    lin = data['linear']
    cv = lin.get('corner_values')
    if not isinstance(cv, dict):
        return None
    fig = new_figure(13.0, 6.5)
    axes = fig.subplots(2, 3).ravel()
    for ax, (name, label) in zip(axes, LINEAR_LABELS.items(), strict=True):
        v = np.array([number(x) for x in cv[name]])
        fin = v[np.isfinite(v)]
        rng = np.random.default_rng(0)  # horizontal jitter only, the values are exact
        ax.scatter(rng.uniform(-0.2, 0.2, fin.size), fin, s=10, alpha=0.6, color='tab:gray')
        w = lin[WORST_KEYS[name]]
        if math.isfinite(number(w['nominal'])):
            ax.axhline(number(w['nominal']), color='tab:green', lw=1.5, label='nominal')
        for key in (WORST_KEYS[name], *ALSO_WORST.get(name, ())):
            if math.isfinite(number(lin[key]['value'])):
                ax.axhline(
                    number(lin[key]['value']),
                    color='tab:red',
                    lw=1.2,
                    ls='--',
                    label='worst found' if key == WORST_KEYS[name] else None,
                )
        ax.set_xticks([])
        ax.set_xlim(-0.5, 0.5)
        bad = v.size - fin.size
        ax.set_title(label + (f'\n{bad} corners unstable' if bad else ''), fontsize=9)
    axes[0].legend(fontsize=8)
    save_png(fig, path, dpi)
    return ReportFigure(
        path,
        'Linear figures over the corners of the box',
        f'Each of the {lin["corners"]} corners (grey), the nominal loop (green) and the worst '
        'set of corners and local search (red, dashed; for crossover and bandwidth the '
        'smallest and the largest).',
    )


def _trajectories(runs: list[WorstRun], path: Path, dpi: int) -> ReportFigure:
    fig = new_figure(13.0, 5.5)
    ax = fig.subplots()
    styles = ['-', '--', ':', '-.']
    for i, r in enumerate(runs):
        ls = '-' if r.label == 'nominal' else styles[1 + i % 3]
        lw = 2.0 if r.label == 'nominal' else 1.0
        e = np.where(r.error_arcsec > 0.0, r.error_arcsec, np.nan)
        ax.plot(
            r.t,
            e,
            ls=ls,
            lw=lw,
            color=COLORS.get(r.allocation),
            label=f'{r.allocation}: {r.label}',
        )
    ax.axhline(SETTLE_BAND / ARCSEC, color='k', lw=0.8, ls=':', label='settling band')
    ax.set_yscale('log')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('|theta - theta_ref| [arcsec]')
    ax.legend(fontsize=8, ncol=2)
    save_png(fig, path, dpi)
    return ReportFigure(
        path,
        'Worst trajectories',
        "The scenario simulated again at the nominal set and at each layer's worst set "
        '(table below), for each allocation; a gap is an error of exactly 0.',
    )


# -- page -----------------------------------------------------------------------------------
def _num(v: object) -> str:
    if isinstance(v, float):
        return f'{v:.6g}'
    return str(v)


def _set_text(s: object) -> str:
    if not isinstance(s, dict) or not s:
        return 'nominal'
    return ', '.join(f'{k}={v:.4g}' for k, v in s.items())


def _rows(rows: list[tuple[object, ...]], header: tuple[str, ...]) -> str:
    head = ''.join(f'<th>{escape(h)}</th>' for h in header)
    body = '\n'.join(
        '<tr>' + ''.join(f'<td>{escape(_num(c))}</td>' for c in r) + '</tr>' for r in rows
    )
    return f'<table>\n<tr>{head}</tr>\n{body}\n</table>'


def _tables(data: dict[str, Any], runs: list[WorstRun]) -> str:
    box = data['box']
    parts = [
        '<h2 id="box">Tolerance box</h2>',
        _rows(
            [
                (k, d['nominal'], d['range'][0], d['range'][1], d['distribution'])
                for k, d in box.items()
            ],
            ('parameter', 'nominal', 'lo', 'hi', 'distribution'),
        ),
    ]
    lin = data['linear']
    rows: list[tuple[object, ...]] = [
        (k, f['nominal'], f['value'], _set_text(f['worst_set']))
        for k, f in lin.items()
        if isinstance(f, dict) and 'nominal' in f
    ]
    rsm = lin.get('robust_stability_margin')
    if isinstance(rsm, dict):
        v = rsm['value'] if rsm['bounded'] else f'>= {rsm["value"]:.4g}'
        rows.append(('robust_stability_margin', '', v, _set_text(rsm['worst_set'])))
    parts += [
        '<h2 id="linear">Linear layer</h2>',
        _rows(rows, ('figure', 'nominal', 'worst', 'worst set')),
    ]
    for key, title in (('large', 'In the large (Wang 1979)'), ('montecarlo', 'Monte Carlo')):
        layers = _allocations(data, key)
        if not layers:
            continue
        rows = []
        for d, _ in layers:
            for name, f in d.items():
                if isinstance(f, dict) and 'worst_set' in f and name != 'layout':
                    vals = [f.get(c, '') for c in ('value', 'p50', 'p95', 'max', 'count')]
                    rows.append((d['allocation'], name, *vals, _set_text(f['worst_set'])))
        parts += [
            f'<h2 id="{key}">{escape(title)}</h2>',
            _rows(
                rows, ('allocation', 'figure', 'value', 'p50', 'p95', 'max', 'count', 'worst set')
            ),
        ]
    parts += [
        '<h2 id="runs">Trajectories simulated</h2>',
        _rows(
            [
                (r.allocation, r.label, float(np.nanmax(r.error_arcsec)), _set_text(r.values))
                for r in runs
            ],
            ('allocation', 'set', 'peak error [arcsec]', 'values'),
        ),
    ]
    return '\n'.join(parts)


def _page(
    data: dict[str, Any], source: Path, figs: list[ReportFigure], tables: str, embed: bool
) -> str:
    when = datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')
    body = '\n'.join(figure_html(f, embed) for f in figs)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>servo_ros robustness: {escape(data['scenario'])}</title>
<style>{CSS}</style>
</head>
<body>
<h1>servo_ros robustness: {escape(data['scenario'])} ({escape(data['allocation'])})</h1>
<p>From <code>{escape(source)}</code>: {escape(data.get('samples', 0))} Monte Carlo sets, seed
{escape(data.get('seed', 0))}. Generated {escape(when)} by <code>servo-ros report</code>.</p>
{body}
{tables}
</body>
</html>
"""


def write_robust_report(
    source: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    embed: bool = False,
    dpi: int = 100,
) -> ReportFiles:
    """Write the robustness PNGs and ``index.html`` of a ``servo-ros robust --json`` file.

    Parameters
    ----------
    source : path
        The JSON file.
    out_dir : path
        Output directory (created).
    embed : bool
        Embed the PNGs in the page (base64).
    dpi : int
        Resolution of the PNGs [dots per inch].

    Raises
    ------
    ConfigError
        ``source`` is not a robust JSON, or ``out_dir`` cannot be written.
    """
    src = Path(source)
    data = load_robust(src)
    out = Path(out_dir)
    runs = worst_runs(data)
    try:
        out.mkdir(parents=True, exist_ok=True)
        figs = [
            f
            for f in (
                _histograms(data, out / 'robust_histograms.png', dpi),
                _margins(data, out / 'robust_margins.png', dpi),
                _trajectories(runs, out / 'robust_worst.png', dpi),
            )
            if f is not None
        ]
        html = out / 'index.html'
        html.write_text(_page(data, src, figs, _tables(data, runs), embed), encoding='utf-8')
    except OSError as exc:
        msg = f'-o {out}: cannot write the report ({exc.strerror or exc})'
        raise ConfigError(msg) from None
    return ReportFiles(dir=out, files=(*(f.path for f in figs), html), html=html)
