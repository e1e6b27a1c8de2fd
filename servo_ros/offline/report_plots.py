"""The figures of ``servo-ros report`` (matplotlib, Agg canvas, imported only here).

Figures are built with the object API (:class:`matplotlib.figure.Figure` on a
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`): no pyplot, no global backend
switch, nothing left open.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.analysis import open_loop_response
from servo_ros.core.simulate import ARCSEC, SETTLE_BAND
from servo_ros.interface import COMMAND, CONTROLLER_STATE, JOINT_STATES, LYAPUNOV, REFERENCE
from servo_ros.offline.aligned import runs
from servo_ros.offline.report import (
    MAX_POINTS,
    ReportData,
    ellipse_points,
    envelope,
    phase_grid,
    shadow_matrix,
    zoom_window,
)

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ['STAGE_COLORS', 'ReportFigure', 'draw_all', 'new_figure', 'save_png']

F64 = NDArray[np.float64]
B = NDArray[np.bool_]

STAGE_COLORS = {
    'amplifier': 'tab:red',
    'integral clamp': 'tab:orange',
    'power stage': 'tab:purple',
}


@dataclass(frozen=True)
class ReportFigure:
    """One PNG of the report: file, heading and caption (plain text)."""

    path: Path
    title: str
    caption: str


def new_figure(w: float, h: float) -> Figure:
    """A figure of ``w`` x ``h`` inches on its own Agg canvas (constrained layout)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: Path, dpi: int) -> Path:
    """Write ``fig`` to ``path`` as PNG; returns ``path``."""
    fig.savefig(path, dpi=dpi, format='png')
    return path


def _shade(ax: Axes, t: F64, flags: B | None, color: str, label: str | None) -> None:
    if flags is None or not flags.any():
        return
    h = float(t[1] - t[0]) if t.size > 1 else 0.0
    for i, (a, b) in enumerate(runs(flags)):
        ax.axvspan(
            t[a], t[b - 1] + h, color=color, alpha=0.15, lw=0, label=label if i == 0 else None
        )


Column = tuple[list['Axes'], slice, str]


def _columns(
    d: ReportData, nrows: int, height: float, ratios: list[float] | None = None
) -> tuple[Figure, list[Column]]:
    """One column for the whole run, and a second one zoomed on the transient if useful."""
    tz = zoom_window(d)
    ncols = 1 if tz is None else 2
    fig = new_figure(10.0 if ncols == 1 else 15.0, height)
    axes = fig.subplots(nrows, ncols, sharex='col', squeeze=False, height_ratios=ratios)
    cols: list[Column] = [([*axes[:, 0]], slice(0, d.t.size), 'whole run')]
    if tz is not None:
        k = int(np.searchsorted(d.t, tz, side='right'))
        cols.append(([*axes[:, 1]], slice(0, min(k + 1, d.t.size)), f'first {tz:g} s'))
    return fig, cols


def _finish_x(axes: list[Axes], t: F64) -> None:
    axes[-1].set_xlabel('time [s]')
    axes[-1].set_xlim(float(t[0]), float(t[-1]))


def _angle(d: ReportData, path: Path, dpi: int) -> ReportFigure:
    fig, cols = _columns(d, 2, 6.5)
    deg = 180.0 / math.pi
    e_all = np.abs(d.error) / ARCSEC
    st = {c.name: c.figures for c in d.checks.checks}.get('settling', {}).get('settle_time_s')
    for j, ((ax1, ax2), sl, what) in enumerate(cols):
        t = d.t[sl]
        ax1.plot(*envelope(t, d.theta[sl] * deg), color='tab:blue', lw=1.2, label='θ (table)')
        ax1.plot(*envelope(t, d.theta_ref[sl] * deg), color='k', lw=1.0, ls='--', label='θ_ref')
        ax1.set_ylabel('angle [deg]')
        ax1.grid(True, alpha=0.3)
        ax1.set_title(f'{d.scenario}: table angle and reference ({what})')
        e = e_all[sl]
        pos = e[e > 0]
        use_log = pos.size > 0 and float(pos.max()) > 100.0 * float(np.percentile(pos, 5))
        ax2.plot(*envelope(t, e), color='tab:blue', lw=1.0, label='|θ − θ_ref|')
        band = SETTLE_BAND / ARCSEC
        ax2.axhline(band, color='tab:green', ls='--', label=f'{band:g} arcsec (settling band)')
        if d.tracking_bound is not None:
            b = d.tracking_bound / ARCSEC
            ax2.axhline(b, color='tab:red', ls='--', label=f'Han 1999 predicted bound {b:.3g}')
        if isinstance(st, float) and st <= t[-1]:
            ax2.axvline(st, color='tab:green', lw=1.0, alpha=0.7, label=f'settled at {st:.3f} s')
        if use_log:
            ax2.set_yscale('log')
            top = float(pos.max())
            ax2.set_ylim(max(float(pos.min()), top * 1e-14) / 2, top * 3)
        ax2.set_ylabel('|θ − θ_ref| [arcsec]' + (' (log)' if use_log else ''))
        ax2.grid(True, which='major', alpha=0.3)
        if j == 0:
            ax1.legend(loc='best')
            ax2.legend(loc='best', fontsize='small')
        _finish_x([ax1, ax2], t)
    cap = (
        f'Top: recorded table angle θ (/{JOINT_STATES} position) and reference θ_ref '
        f'(/{REFERENCE}) [deg]. Bottom: the error |θ − θ_ref| [arcsec] (log scale where it '
        'spans more than two decades), with the 1 arcsec band of the settling check.'
        + (' Right: the same, zoomed on the transient.' if len(cols) > 1 else '')
    )
    return ReportFigure(save_png(fig, path, dpi), 'Angle and error', cap)


def _stages(d: ReportData, path: Path, dpi: int) -> ReportFigure:
    fig, cols = _columns(d, 2, 6.5, ratios=[3, 1])
    p = d.params
    flags = {'amplifier': d.amp_sat, 'integral clamp': d.int_sat, 'power stage': d.power_sat}
    clamp, dl, al = p.effective_integral.clamp, p.plant.drive_limit, p.amplifier.limit
    same = math.isclose(clamp, dl)
    h = p.sample_period
    for j, ((ax, lanes), sl, what) in enumerate(cols):
        t = d.t[sl]
        for name, f in flags.items():
            _shade(ax, t, None if f is None else f[sl], STAGE_COLORS[name], f'{name} saturated')
        for y, label, style in (
            (d.u_amp, 'u_amp (amplifier out)', {'color': 'tab:gray', 'lw': 0.8}),
            (d.u2, 'u2 (integral stage out)', {'color': 'tab:blue', 'lw': 1.2}),
            (d.drive, 'drive (command)', {'color': 'tab:brown', 'lw': 1.0, 'ls': '--'}),
        ):
            if y is not None:
                ax.plot(*envelope(t, y[sl]), label=label, **style)  # type: ignore[arg-type]
        limits = [(clamp, 'tab:orange', f'±{clamp:g} V clamp' + (' = drive limit' * same))]
        if not same:
            limits.append((dl, 'tab:purple', f'±{dl:g} V drive limit'))
        if d.u_amp is not None:
            limits.append((al, 'tab:red', f'±{al:g} V amplifier limit'))
        sigs = [np.abs(y[sl]) for y in (d.u_amp, d.u2, d.drive) if y is not None]
        top = max((float(np.nanmax(s)) for s in sigs if np.any(np.isfinite(s))), default=1.0)
        shown = [lim for lim in limits if lim[0] <= 1.5 * top]  # limits far off scale hide it
        for value, color, label in shown:
            ax.axhline(value, color=color, lw=0.8, ls=':', label=label)
            ax.axhline(-value, color=color, lw=0.8, ls=':')
        ymax = 1.1 * max([top, *(v for v, _, _ in shown)])
        ax.set_ylim(-ymax, ymax)
        off = ', '.join(f'±{v:g} V' for v, _, _ in limits if v > 1.5 * top)
        ax.set_ylabel('[V]' + (f'  (limit {off} off scale)' if off else ''))
        ax.set_title(f'{d.scenario}: controller stages, {p.allocation.value} allocation ({what})')
        ax.grid(True, alpha=0.3)
        for i, name in enumerate(flags):
            f = flags[name]
            if f is not None:
                spans = [(d.t[a], (b - a) * h) for a, b in runs(f[sl])]
                lanes.broken_barh(spans, (i - 0.35, 0.7), color=STAGE_COLORS[name])
        lanes.set_yticks(
            range(len(flags)),
            [
                f'{n}\n{int(f.sum()) if f is not None else "n/a"} samples' if j == 0 else n
                for n, f in flags.items()
            ],
            fontsize='small',
        )
        lanes.set_ylim(len(flags) - 0.5, -0.5)
        lanes.grid(True, axis='x', alpha=0.3)
        if j == 0:
            ax.legend(loc='upper right', fontsize='small', ncols=2, framealpha=0.9)
        _finish_x([ax, lanes], t)
    cap = (
        'Top: amplifier output u_amp, integral-stage output u2 and the commanded drive '
        f'(/{CONTROLLER_STATE}, /{COMMAND}) [V] with the stage limits; shaded: the '
        'samples where a stage saturates. Bottom: the saturation intervals per stage '
        f'(amplifier and integral clamp from /{CONTROLLER_STATE}, power stage from '
        f'/{LYAPUNOV}); the counts are for the whole run.'
        + (' Right: zoom on the transient.' if len(cols) > 1 else '')
    )
    return ReportFigure(save_png(fig, path, dpi), 'Saturating stages', cap)


def _symlog_ticks(ax: Axes, top: float, lin: float) -> None:
    from matplotlib.ticker import NullLocator

    lo, hi = math.ceil(math.log10(lin)), math.floor(math.log10(top))
    step = max(1, math.ceil((hi - lo + 1) / 4))
    dec = [10.0**k for k in range(hi, lo - 1, -step)]
    ax.set_yticks([*dec, 0.0, *(-x for x in dec)])
    ax.yaxis.set_minor_locator(NullLocator())


def _lyapunov(d: ReportData, path: Path, dpi: int) -> ReportFigure | None:
    if d.V is None:
        return None
    fig, cols = _columns(d, 3, 8.5, ratios=[1.2, 1, 1])
    h = d.params.sample_period
    fd = np.concatenate([np.diff(d.V) / h, [np.nan]])
    series: list[tuple[str, F64, dict[str, object]]] = []
    if d.dvdt_model is not None:
        style = {'color': 'tab:blue', 'lw': 1.2}
        series.append(('model (real field at the recorded state)', d.dvdt_model, style))
    if d.dvdt_measured is not None:
        series.append(('measured (monitor)', d.dvdt_measured, {'color': 'tab:orange', 'lw': 0.9}))
    series.append(('ΔV/h of the recorded V', fd, {'color': 'k', 'lw': 0.7, 'ls': ':'}))
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = [(lab, y / d.V, kw) for lab, y, kw in series]
    for j, ((ax1, ax2, ax3), sl, what) in enumerate(cols):
        t = d.t[sl]
        V = d.V[sl]
        _shade(ax1, t, d.c_star >= V, 'tab:green', 'V ≤ c* (certified region)')
        ax1.plot(*envelope(t, V), color='tab:blue', lw=1.2, label='V (monitor)')
        ax1.axhline(d.c_star, color='tab:green', lw=1.2, ls='--', label=f'c* = {d.c_star:.4g}')
        vp = V[np.isfinite(V) & (V > 0)]
        if vp.size and float(vp.max()) > 100.0 * float(vp.min()):
            ax1.set_yscale('log')
        ax1.set_ylabel('V' + (' (log)' if ax1.get_yscale() == 'log' else ''))
        ax1.set_title(f'{d.scenario}: Lyapunov function along the run ({what})')
        ax1.grid(True, alpha=0.3)
        allv = np.concatenate([np.abs(y[sl][np.isfinite(y[sl])]) for _, y, _ in series])
        allv = allv[allv > 0]
        for (label, y, kw), (_, r, _) in zip(series, rel, strict=True):
            ax2.plot(*envelope(t, y[sl]), label=label, **kw)  # type: ignore[arg-type]
            ax3.plot(*envelope(t, r[sl]), label=label, **kw)  # type: ignore[arg-type]
        for ax in (ax2, ax3):
            ax.axhline(0.0, color='k', lw=0.6)
            ax.grid(True, alpha=0.3)
        if allv.size:
            top = float(allv.max())
            lin = top * 1e-6
            ax2.set_yscale('symlog', linthresh=lin)
            ax2.set_ylim(-top * 3, top * 3)
            _symlog_ticks(ax2, top, lin)
        ax2.set_ylabel('dV/dt [1/s] (symlog)')
        r_ok = np.concatenate([r[sl][np.isfinite(r[sl])] for _, r, _ in rel])
        if r_ok.size:
            lo, hi = (float(v) for v in np.percentile(r_ok, [0.5, 99.5]))
            lo, hi = min(lo, 0.0), max(hi, 0.0)
            if float(r_ok.max()) > hi:  # keep some of a brief growth of V in view
                hi = min(float(r_ok.max()), max(hi, -lo))
            pad = 0.08 * max(hi - lo, 1e-12)
            ax3.set_ylim(lo - pad, hi + pad)
        ax3.set_ylabel('(dV/dt)/V [1/s]')
        if j == 0:
            ax1.legend(loc='best')
            ax2.legend(loc='best', fontsize='small', title='dV/dt', title_fontsize='small')
        _finish_x([ax1, ax2, ax3], t)
    cap = (
        f'Top: V (Wang 1979 eq. (26) P) published by /{LYAPUNOV}, with the certified '
        'level c*; shaded where V ≤ c*. Middle: dV/dt on a symmetric log scale (linear '
        "within 10⁻⁶ of its peak): the monitor's model value along the real switched field, "
        'its measured value when recorded, and the finite difference of the recorded V. '
        'Bottom: the same divided by V, i.e. the decay rate d(ln V)/dt, which stays '
        'readable when V is tiny (0.5-99.5 % range shown). Positive = V grows.'
        + (' Right: zoom on the transient.' if len(cols) > 1 else '')
        + (
            ' The reference moves: the model dV/dt is that of the autonomous loop and '
            'leaves out the forcing by the reference, so it need not match ΔV/h.'
            if d.moving
            else ''
        )
    )
    return ReportFigure(save_png(fig, path, dpi), 'Lyapunov function', cap)


def _phase_panel(
    ax: Axes,
    d: ReportData,
    bounds: tuple[float, float, float, float],
    hidden: F64,
    shadow: F64,
    title: str,
    k_slice: int | None,
) -> dict[str, Artist]:
    """Draw one phase-portrait panel; returns its legend handles by label."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    x1, x2, V, dV, lab = phase_grid(d, bounds, hidden)
    handles: dict[str, Artist] = {}
    top = float(np.max(dV))
    if top > 0.0:
        ax.contourf(x1, x2, dV, levels=[0.0, top], colors=['tab:red'], alpha=0.22)
        handles['dV/dt ≥ 0 on the slice'] = Patch(color='tab:red', alpha=0.3)
    vmin, vmax = float(np.min(V)), float(np.max(V))
    lo = max(vmin, vmax * 1e-6, d.c_star * 1e-3)
    if vmax > lo:
        levels = np.geomspace(lo, vmax, 8)[1:-1]
        levels = levels[np.abs(np.log(levels / d.c_star)) > 0.5]
        if levels.size:
            cs = ax.contour(x1, x2, V, levels=levels, colors='tab:gray', linewidths=0.7)
            ax.clabel(cs, fmt='%.3g', fontsize=7)
            handles['V = const on the slice (labelled)'] = Line2D([], [], color='tab:gray', lw=0.7)
    if vmin < d.c_star < vmax:
        ax.contour(x1, x2, V, levels=[d.c_star], colors='tab:green', linewidths=2.0)
        handles['V = c* on the slice'] = Line2D([], [], color='tab:green', lw=2.0)
    handles['projection of the set V ≤ c* onto (x1, x2)'] = ax.plot(
        shadow[:, 0], shadow[:, 1], color='tab:green', lw=1.2, ls='--'
    )[0]
    for bit, (name, ls) in enumerate(zip(STAGE_COLORS, ('-', '-.', ':'), strict=True)):
        b = (lab >> bit) & 1
        if b.any() and not b.all():
            style = {'colors': STAGE_COLORS[name], 'linewidths': 1.0, 'linestyles': ls}
            ax.contour(x1, x2, b.astype(float), levels=[0.5], **style)  # type: ignore[arg-type]
            handles[f'{name} saturation boundary on the slice'] = Line2D(
                [], [], color=STAGE_COLORS[name], lw=1.0, ls=ls
            )
    X = d.X
    handles['recorded trajectory'] = ax.plot(X[:, 0], X[:, 1], color='k', lw=1.0)[0]
    up = np.nan_to_num(d.dvdt_model) >= 0.0 if d.dvdt_model is not None else None
    if up is not None and up.any():
        k = np.flatnonzero(up)[:: max(1, int(up.sum()) // MAX_POINTS)]
        handles['recorded samples with dV/dt ≥ 0'] = ax.plot(
            X[k, 0], X[k, 1], '.', color='tab:red', ms=3
        )[0]
    handles['start'] = ax.plot(X[0, 0], X[0, 1], 'o', color='tab:blue', ms=7)[0]
    handles['end'] = ax.plot(X[-1, 0], X[-1, 1], 's', color='tab:blue', mfc='none', ms=7)[0]
    if k_slice is not None:
        handles[f'the slice point, t = {d.t[k_slice]:.4f} s'] = ax.plot(
            X[k_slice, 0], X[k_slice, 1], 'D', color='tab:orange', ms=7, mec='k', mew=0.5
        )[0]
    if d.x_star is not None:
        handles['x* (V = c*, dV/dt = 0), projected'] = ax.plot(
            d.x_star[0], d.x_star[1], '*', color='tab:green', ms=11, mec='k', mew=0.5
        )[0]
    (lo1, hi1, lo2, hi2) = bounds
    if not np.any((X[:, 0] >= lo1) & (X[:, 0] <= hi1) & (X[:, 1] >= lo2) & (X[:, 1] <= hi2)):
        box = {'facecolor': 'white', 'alpha': 0.8, 'lw': 0}
        ax.text(0.5, 0.97, 'the trajectory never enters this view', transform=ax.transAxes,
                ha='center', va='top', color='tab:red', bbox=box)  # fmt: skip
    ax.set_xlim(bounds[0], bounds[1])
    ax.set_ylim(bounds[2], bounds[3])
    ax.set_xlabel('x₁ = Kg·(θ − θ_ref) [V]')
    ax.set_ylabel('x₂ = 10·(ω − ω_ref), ω in rad/s')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return handles


def _bounds(pts: F64, pad: float) -> tuple[float, float, float, float]:
    """Padded ``(x1 lo, x1 hi, x2 lo, x2 hi)`` around the first two columns of ``pts``."""
    lo, hi = np.min(pts[:, :2], axis=0), np.max(pts[:, :2], axis=0)
    w = np.where(hi > lo, hi - lo, np.maximum(np.abs(lo), 1e-9))
    a, b = lo - pad * w, hi + pad * w
    return float(a[0]), float(b[0]), float(a[1]), float(b[1])


def _phase(d: ReportData, path: Path, dpi: int, k_slice: int | None) -> ReportFigure:
    P = d.lyap.P
    shadow = ellipse_points(shadow_matrix(P), d.c_star)
    if k_slice is None:
        hidden = np.zeros(P.shape[0] - 2)
        where = 'x3 = u_c = 0 and every lead state q_i = 0'
    else:
        hidden = d.X[k_slice, 2:]
        where = (
            f'x3 = u_c and the lead states q_i fixed at their recorded values at '
            f't = {d.t[k_slice]:.4f} s (u_c = {hidden[0]:.4g} V)'
        )
    fig = new_figure(14, 7.0)
    axa, axb = fig.subplots(1, 2)
    X = d.X[:, :2]
    handles = _phase_panel(axa, d, _bounds(X, 0.08), hidden, shadow, 'whole trajectory', k_slice)
    zoom = _bounds(shadow, 0.25)
    handles |= _phase_panel(axb, d, zoom, hidden, shadow, 'around the set V ≤ c*', k_slice)
    labels = list(handles)
    fig.legend(list(handles.values()), labels, loc='outside lower center', ncols=4, fontsize=8)
    fig.suptitle(
        f'{d.scenario}: phase portrait in the Wang 1979 coordinates\n'
        f'background: the slice {where}',
        fontsize='medium',
    )
    cap = (
        'The recorded trajectory in the Wang 1979 analysis coordinates (eq. (13), error form) '
        'x1 = Kg·(θ − θ_ref) [V] and x2 = 10·(ω − ω_ref), over level sets of V and the '
        'region where dV/dt ≥ 0 along the real switched field (LoopModel.field, '
        f'loop_lyapunov). The background is the 2-D slice {where}. The trajectory itself '
        'moves through the other coordinates, so it may cross the slice level sets: its own '
        'dV/dt ≥ 0 samples (evaluated at the full recorded state) are marked red, and the '
        'dashed ellipse is the projection onto (x1, x2) of the full set V ≤ c*, which holds '
        'the projection of every state with V ≤ c*. Left: the whole trajectory; right: '
        'zoom around the certified set.'
    )
    return ReportFigure(save_png(fig, path, dpi), 'Phase portrait', cap)


def _bode(d: ReportData, path: Path, dpi: int) -> ReportFigure:
    p, a = d.params, d.analysis
    w_nyq = math.pi / p.sample_period
    w_first = min(
        a.crossover, a.phase_crossover_low if math.isfinite(a.phase_crossover_low) else a.crossover
    )
    w = np.geomspace(10.0 ** math.floor(math.log10(w_first / 30.0)), 0.999 * w_nyq, 3000)
    L = open_loop_response(p, w, sampled=True)
    Lc = open_loop_response(p, w, sampled=False)

    def phase(x: NDArray[np.complex128]) -> F64:
        ph = np.degrees(np.unwrap(np.angle(x)))
        k = int(np.argmin(np.abs(w - a.crossover)))
        out: F64 = ph - 360.0 * math.floor(ph[k] / 360.0 + 1.0)
        return out

    fig = new_figure(10, 7.5)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    sampled = {'color': 'tab:blue', 'lw': 1.4}
    continuous = {'color': 'tab:gray', 'lw': 0.9, 'ls': '--'}
    h_ms = f'h = {p.sample_period * 1e3:g} ms'
    ax1.semilogx(w, 20 * np.log10(np.abs(L)), label=f'sampled loop ({h_ms})', **sampled)
    ax1.semilogx(w, 20 * np.log10(np.abs(Lc)), label='continuous loop', **continuous)
    ax1.axhline(0.0, color='k', lw=0.7)
    ph, phc = phase(L), phase(Lc)
    ax2.semilogx(w, ph, label='sampled loop', **sampled)
    ax2.semilogx(w, phc, label='continuous loop', **continuous)
    ax2.axhline(-180.0, color='k', lw=0.7)
    arrow = {'arrowstyle': '<->', 'color': 'tab:red', 'lw': 1.2}
    for ax in (ax1, ax2):
        ax.axvline(a.crossover, color='tab:green', lw=1.0, ls=':')
        ax.axvline(w_nyq, color='k', lw=0.8, ls='-.')
    y_top = ax1.get_ylim()[1] * 0.85
    wc_text = f'crossover\n{a.crossover:.4g} rad/s'
    ax1.text(a.crossover * 1.08, y_top, wc_text, color='tab:green', fontsize=8, va='top')
    ax1.text(w_nyq * 0.93, y_top, 'Nyquist', rotation=90, ha='right', va='top', fontsize=8)
    pc = float(np.interp(math.log(a.crossover), np.log(w), ph))
    ax2.annotate('', (a.crossover, -180.0), (a.crossover, pc), arrowprops=arrow)
    pm_text = f'PM {a.phase_margin_deg:.3g}°'
    ax2.text(a.crossover * 1.1, (pc - 180.0) / 2, pm_text, color='tab:red', va='center')
    for wx, m, label in (
        (a.phase_crossover_high, -a.gain_margin_db, 'GM'),
        (a.phase_crossover_low, a.gain_reduction_margin_db, 'gain-reduction margin'),
    ):
        if not (math.isfinite(wx) and wx < w[-1] and math.isfinite(m)):
            continue
        ax1.annotate('', (wx, 0.0), (wx, m), arrowprops=arrow)
        text = f'{label} {abs(m):.3g} dB\nat {wx:.4g} rad/s'
        x, ha = (wx * 1.1, 'left') if m < 0 else (wx / 1.1, 'right')
        ax1.text(x, m / 2, text, color='tab:red', fontsize=8, va='center', ha=ha)
        ax2.plot(wx, -180.0, 'o', color='tab:red', ms=5)
    ax1.set_ylabel('|L| [dB]')
    ax1.set_title(
        f'{d.scenario}: open loop L (broken at the drive): crossover '
        f'{a.crossover:.4g} rad/s, PM {a.phase_margin_deg:.3g}°, '
        f'GM {a.gain_margin_db:.3g} dB / −{a.gain_reduction_margin_db:.3g} dB'
    )
    ax1.grid(True, which='both', alpha=0.3)
    ax1.legend(loc='lower left', fontsize='small')
    lo = max(float(np.min(ph)), -720.0)
    ax2.set_ylim(math.floor(lo / 45.0) * 45.0, math.ceil(float(np.max(ph)) / 45.0) * 45.0)
    ax2.set_yticks(np.arange(ax2.get_ylim()[0], ax2.get_ylim()[1] + 1, 45.0))
    ax2.set_ylabel('phase of L [deg]')
    ax2.set_xlabel('ω [rad/s]')
    ax2.grid(True, which='both', alpha=0.3)
    ax2.legend(loc='upper left', fontsize='small')
    ax2.set_xlim(w[0], w_nyq * 1.05)
    cap = (
        'Bode plot of the design: the sampled open loop L(e^{jωh}) (ZOH plant, discrete '
        'controller, analysis.open_loop_response) in dB and degrees, the continuous loop '
        'dashed for comparison. Marked: gain crossover and phase margin, the upper gain '
        'margin at the phase crossing above the crossover, and the gain-reduction margin '
        'of this conditionally stable loop at the phase crossing below it.'
    )
    return ReportFigure(save_png(fig, path, dpi), 'Bode plot of the design', cap)


def draw_all(
    d: ReportData, out: Path, *, k_slice: int | None = None, dpi: int = 100
) -> list[ReportFigure]:
    """Draw every figure the data allows into ``out``; returns them in page order."""
    figs: list[ReportFigure | None] = [
        _angle(d, out / 'angle.png', dpi),
        _stages(d, out / 'stages.png', dpi) if d.u2 is not None or d.drive is not None else None,
        _lyapunov(d, out / 'lyapunov.png', dpi),
        _phase(d, out / 'phase.png', dpi, k_slice),
        _bode(d, out / 'bode.png', dpi),
    ]
    return [f for f in figs if f is not None]
