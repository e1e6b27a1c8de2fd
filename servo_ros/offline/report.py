"""``servo-ros report``: plots and one HTML page of a recorded run.

The run is decoded (:func:`~servo_ros.offline.record.load_run`), judged
(:func:`~servo_ros.offline.checks.run_checks`) and drawn: angle and error, the saturating
stages, V(t) against c*, the phase portrait in the Wang 1979 analysis coordinates and the
design's Bode plot.  The figures are drawn by :mod:`~servo_ros.offline.report_plots` and the
page by :mod:`~servo_ros.offline.report_html`; matplotlib is imported only when a report is
written, so the rest of the package does not need it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.analysis import LoopAnalysis, analyze
from servo_ros.core.certify import loop_region, region_label
from servo_ros.core.loop import LoopModel
from servo_ros.core.lyapunov import LyapunovFunction
from servo_ros.core.params import LoopParams
from servo_ros.core.region import SearchOptions
from servo_ros.errors import BagFormatError, ConfigError, check_finite
from servo_ros.offline.aligned import align
from servo_ros.offline.checks import CheckReport, check_aligned
from servo_ros.offline.record import RunRecord, load_run

__all__ = [
    'PLOT_FILES',
    'ReportData',
    'ReportFiles',
    'ellipse_points',
    'envelope',
    'phase_grid',
    'report_data',
    'shadow_matrix',
    'write_report',
    'zoom_window',
]

F64 = NDArray[np.float64]
B = NDArray[np.bool_]

PLOT_FILES = ('angle.png', 'stages.png', 'lyapunov.png', 'phase.png', 'bode.png')
"""The PNG files of a full report, in page order (a plot whose data is missing is left out)."""

MAX_POINTS = 20000
"""Samples per plotted line before min/max decimation (1 kHz runs longer than 20 s)."""

_REGION_OPTIONS = SearchOptions(n_directions=1024, n_verify=0)
"""c* recomputed for the page: the options of the synthetic bags (a few tenths of a second)."""


@dataclass(frozen=True)
class ReportData:
    """The series and figures a report draws, all aligned on the plant samples.

    Attributes
    ----------
    bag : str
        The bag directory.
    scenario : str
        Scenario name (recorded, or given).
    params : LoopParams
        The loop that produced the run.
    checks : CheckReport
        The offline verdicts.
    analysis : LoopAnalysis
        Margins of the sampled design.
    lyap : LyapunovFunction
        V of the loop (Wang 1979 eq. (26) P), in analysis coordinates.
    t : ndarray
        Time since the first sample [s].
    t0_ns : int
        Stamp of the first sample [ns].
    theta, theta_ref : ndarray
        Table angle and reference [rad].
    error : ndarray
        ``theta - theta_ref`` [rad].
    u_amp, u2, drive : ndarray or None
        Amplifier output, integral-stage output and commanded drive [V].
    amp_sat, int_sat, power_sat : ndarray of bool or None
        Saturation flags per stage.
    V, dvdt_model, dvdt_measured : ndarray or None
        Published (else recomputed) V [-], its model derivative along the real field and
        the monitor's measured derivative [1/s] (None when not recorded).
    c_star : float
        The certified level c*: as published by the monitor, else recomputed.
    c_star_recomputed : float
        c* recomputed here (:func:`~servo_ros.core.certify.loop_region`).
    x_star : ndarray or None
        The state where the level c* touches ``dV/dt = 0`` (analysis coordinates).
    X : ndarray, shape (N, n)
        Analysis coordinates of the recorded trajectory (Wang 1979 eq. (13), error form:
        ``x1 = Kg (theta - theta_ref)``, ``x2 = 10 (omega - omega_ref)``); columns x3.. are
        NaN when the controller state was not recorded.
    alarms : tuple of str
        Distinct ERROR statuses on ``/diagnostics``.
    moving : bool
        The reference moves (a tracking run).
    tracking_bound : float or None
        The Han 1999 predicted maximum steady-state error [rad], when recorded.
    """

    bag: str
    scenario: str
    params: LoopParams
    checks: CheckReport
    analysis: LoopAnalysis
    lyap: LyapunovFunction
    t: F64
    t0_ns: int
    theta: F64
    theta_ref: F64
    error: F64
    u_amp: F64 | None
    u2: F64 | None
    drive: F64 | None
    amp_sat: B | None
    int_sat: B | None
    power_sat: B | None
    V: F64 | None
    dvdt_model: F64 | None
    dvdt_measured: F64 | None
    c_star: float
    c_star_recomputed: float
    x_star: F64 | None
    X: F64
    alarms: tuple[str, ...]
    moving: bool
    tracking_bound: float | None

    @property
    def hidden_known(self) -> bool:
        """Whether x3.. (integral and lead capacitors) were recorded."""
        return bool(np.all(np.isfinite(self.X[:, 2:])))


@dataclass(frozen=True)
class ReportFiles:
    """What :func:`write_report` wrote.

    Attributes
    ----------
    dir : Path
        The output directory.
    files : tuple of Path
        Every file written (the PNGs, then ``index.html``).
    html : Path
        The page.
    """

    dir: Path
    files: tuple[Path, ...]
    html: Path

    def to_dict(self) -> dict[str, object]:
        """JSON form ``{"dir", "files", "html"}``."""
        return {
            'dir': str(self.dir),
            'files': [str(f) for f in self.files],
            'html': str(self.html),
        }


def envelope(t: F64, y: F64) -> tuple[F64, F64]:
    """Min/max decimation to about :data:`MAX_POINTS` points (peaks are kept)."""
    n = t.size
    if n <= MAX_POINTS:
        return t, y
    m = MAX_POINTS // 2
    k = n // m
    tt = t[: m * k].reshape(m, k)
    yy = y[: m * k].reshape(m, k)
    imin = np.nanargmin(np.where(np.isnan(yy), np.inf, yy), axis=1)
    imax = np.nanargmax(np.where(np.isnan(yy), -np.inf, yy), axis=1)
    lo, hi = np.minimum(imin, imax), np.maximum(imin, imax)
    r = np.arange(m)
    t_out = np.column_stack([tt[r, lo], tt[r, hi]]).ravel()
    y_out = np.column_stack([yy[r, lo], yy[r, hi]]).ravel()
    return t_out, y_out


def report_data(rec: RunRecord, *, scenario: str | None = None) -> ReportData:
    """Align and derive everything a report draws from a decoded run.

    Raises
    ------
    BagFormatError
        Fewer than two plant samples.
    ConfigError
        The bag names no scenario and none is given.
    """
    n = int(rec.stamps.size)
    if n < 2:
        msg = f'{rec.bag}: {n} plant sample(s); a report needs at least 2'
        raise BagFormatError(msg)
    run = align(rec, scenario=scenario)
    checks = check_aligned(run, scenario=scenario)
    params, lyap, X = run.loop, run.lyap, run.X
    hidden = run.hidden_known
    V = run.v_published
    if V is None and hidden:
        V = run.v_recomputed
    dv = run.dvdt_model
    if dv is None and hidden:
        dv = lyap.dVdt(X, LoopModel(params).field)
    region = loop_region(params, lyap, options=_REGION_OPTIONS)
    c_star = run.c_star if run.c_star is not None else float(region.c_star)
    x_star = region.x_star
    trk = {c.name: c.figures for c in checks.checks}.get('tracking', {})
    bound = trk.get('predicted_max_error_rad')
    return ReportData(
        bag=str(rec.bag),
        scenario=run.scenario,
        params=params,
        checks=checks,
        analysis=analyze(params),
        lyap=lyap,
        t=run.t,
        t0_ns=int(rec.stamps[0]),
        theta=run.theta,
        theta_ref=run.theta_ref,
        error=run.error,
        u_amp=run.u_amp,
        u2=run.u2,
        drive=run.drive,
        amp_sat=run.amp_saturated,
        int_sat=run.integral_clamped,
        power_sat=run.power_saturated,
        V=V,
        dvdt_model=dv,
        dvdt_measured=run.dvdt_measured,
        c_star=c_star,
        c_star_recomputed=float(region.c_star),
        x_star=np.asarray(x_star, dtype=np.float64) if x_star is not None else None,
        X=X,
        alarms=tuple(rec.alarms()),
        moving=run.moving,
        tracking_bound=float(bound) if isinstance(bound, float) else None,
    )


def _nice_ceil(x: float) -> float:
    """Smallest 1, 2 or 5 times a power of ten that is >= x."""
    e = 10.0 ** math.floor(math.log10(x))
    return next(m * e for m in (1.0, 2.0, 5.0, 10.0) if m * e >= x * (1 - 1e-12))


def zoom_window(d: ReportData) -> float | None:
    """End [s] of the transient worth a zoomed column, or None when the whole run is busy.

    The transient lasts until the error last exceeds 1 % of its maximum, a stage last
    saturates or V last exceeds c*; the window is 1.5 times that, rounded up to 1-2-5.
    """
    if d.moving or d.t.size < 10:
        return None
    e = np.abs(d.error)
    last = [int(np.flatnonzero(e > 0.01 * float(e.max()))[-1]) if e.max() > 0 else 0]
    for f in (d.amp_sat, d.int_sat, d.power_sat):
        if f is not None and f.any():
            last.append(int(np.flatnonzero(f)[-1]))
    if d.V is not None and np.any(d.c_star < d.V):
        last.append(int(np.flatnonzero(d.c_star < d.V)[-1]))
    t_end = float(d.t[-1])
    tz = _nice_ceil(max(1.5 * float(d.t[max(last)]), 20 * d.params.sample_period))
    return tz if tz <= 0.5 * t_end else None


def phase_grid(
    d: ReportData, bounds: tuple[float, float, float, float], hidden: F64, *, n: int = 201
) -> tuple[F64, F64, F64, F64, NDArray[np.int64]]:
    """V, dV/dt and the saturation labels on the slice ``(x1, x2, hidden)``.

    Returns ``(x1, x2, V, dVdt, label)``; the last three have shape ``(n, n)`` indexed
    ``[x2, x1]`` (labels: bit 0 amplifier, 1 integral clamp, 2 power stage).
    """
    x1 = np.linspace(bounds[0], bounds[1], n)
    x2 = np.linspace(bounds[2], bounds[3], n)
    g1, g2 = np.meshgrid(x1, x2)
    G = np.empty((n * n, d.X.shape[1]))
    G[:, 0], G[:, 1] = g1.ravel(), g2.ravel()
    G[:, 2:] = hidden
    V = d.lyap.V(G).reshape(n, n)
    dV = d.lyap.dVdt(G, LoopModel(d.params).field).reshape(n, n)
    lab = np.asarray(region_label(d.params)(G)).reshape(n, n)  # type: ignore[operator]
    return x1, x2, V, dV, lab


def ellipse_points(S: F64, c: float) -> F64:
    """Points of ``{x : x^T S x = c}`` (2-D), shape (m, 2)."""
    a = np.linspace(0.0, 2.0 * math.pi, 361)
    L = np.linalg.cholesky(S)
    u = np.column_stack([np.cos(a), np.sin(a)]) * math.sqrt(c)
    out: F64 = np.linalg.solve(L.T, u.T).T
    return out


def shadow_matrix(P: F64) -> F64:
    """2x2 form S with ``min over x3.. of V(x) = [x1 x2] S [x1 x2]^T`` (Schur complement).

    ``{x_a : x_a^T S x_a <= c}`` is the projection onto ``(x1, x2)`` of ``{V <= c}``.
    """
    Paa, Pab, Pbb = P[:2, :2], P[:2, 2:], P[2:, 2:]
    out: F64 = Paa - Pab @ np.linalg.solve(Pbb, Pab.T) if P.shape[0] > 2 else Paa.copy()
    return out


def _check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        msg = f"parameter 'output' = '{out}' is an existing file: expected a directory"
        raise ConfigError(msg)
    if (out / 'metadata.yaml').exists():
        msg = f"parameter 'output' = '{out}' is a bag directory: write the report elsewhere"
        raise ConfigError(msg)


def write_report(
    bag: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    scenario: str | None = None,
    slice_time: float | None = None,
    embed: bool = False,
    dpi: int = 100,
) -> ReportFiles:
    """Write the PNG plots and ``index.html`` of a recorded run into ``out_dir``.

    Parameters
    ----------
    bag : path
        Bag directory.
    out_dir : path
        Output directory (created; files of an earlier report are overwritten).
    scenario : str, optional
        Judge against this scenario instead of the recorded one.
    slice_time : float, optional
        Time [s] of the recorded sample whose x3.. (integral and lead capacitors) fix the
        phase-portrait slice; default: the slice x3.. = 0.
    embed : bool
        Embed the PNGs in the page as base64 instead of referencing them.
    dpi : int
        Resolution of the PNGs [dots per inch].

    Raises
    ------
    BagError, BagFormatError
        Missing, truncated or foreign bag.
    ConfigError
        ``out_dir`` is an existing file or a bag, or ``slice_time`` lies outside the run.
    """
    out = Path(out_dir)
    _check_out_dir(out)
    rec = load_run(bag)
    data = report_data(rec, scenario=scenario)
    k_slice = None
    if slice_time is not None:
        ts = check_finite('slice_time', slice_time)
        if not data.t[0] <= ts <= data.t[-1]:
            msg = f"parameter 'slice_time' = {ts!r} is out of range: allowed [0, {data.t[-1]:g}] s"
            raise ConfigError(msg)
        if not data.hidden_known:
            msg = "parameter 'slice_time' needs the controller state, which was not recorded"
            raise ConfigError(msg)
        k_slice = int(np.argmin(np.abs(data.t - ts)))
    from servo_ros.offline.report_html import write_page
    from servo_ros.offline.report_plots import draw_all

    try:
        out.mkdir(parents=True, exist_ok=True)
        figures = draw_all(data, out, k_slice=k_slice, dpi=dpi)
        html = write_page(data, out, figures, embed=embed)
    except OSError as exc:
        msg = f"parameter 'output' = '{out}': cannot write the report ({exc.strerror or exc})"
        raise ConfigError(msg) from None
    files = (*(f.path for f in figures), html)
    return ReportFiles(dir=out, files=files, html=html)
