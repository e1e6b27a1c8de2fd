"""Monte Carlo of a scenario over parameter sets: one vectorised batch per chunk of sets.

:func:`simulate_sets` is :func:`~servo_ros.core.batch.simulate_batch` with one loop per
trajectory: every coefficient of the controller and the plant is an array over the sets, the
arithmetic and its order are those of ``Controller.step`` and ``Plant.step`` (tested to agree
bit for bit with :func:`~servo_ros.core.simulate.simulate` set by set), and the reference of
the scenario is followed as :func:`~servo_ros.core.simulate.simulate` follows it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.controller import integral_coefficients
from servo_ros.core.discretize import lead_stage
from servo_ros.core.params import DerivativeKind, LoopParams
from servo_ros.core.reference import Profile
from servo_ros.core.simulate import SETTLE_BAND
from servo_ros.errors import ConfigError, check_positive

__all__ = ['METRICS', 'SetMetrics', 'simulate_sets']

F64 = NDArray[np.float64]

METRICS: dict[str, str] = {
    'settle_time_s': 'time after which |theta - theta_ref| <= 1 arcsec to the end [s]',
    'overshoot_pct': 'largest excursion past the reference, in % of the initial error [%]',
    'peak_error_rad': 'largest |theta - theta_ref| [rad]',
    'amplifier_saturation_s': 'time the signal amplifier is saturated [s]',
    'integral_saturation_s': 'time the integral correction is clamped [s]',
    'power_saturation_s': 'time the power stage limits the drive [s]',
}
"""Per-trajectory figures of :class:`SetMetrics` and what they mean."""


@dataclass(frozen=True)
class SetMetrics:
    """Figures of one trajectory per parameter set, arrays of shape (m,).

    Attributes
    ----------
    settle_time_s : ndarray
        See :data:`METRICS`; NaN when the run did not settle.
    overshoot_pct, peak_error_rad : ndarray
        See :data:`METRICS` (overshoot NaN when the initial error is zero).
    amplifier_saturation_s, integral_saturation_s, power_saturation_s : ndarray
        See :data:`METRICS`.
    diverged : ndarray of bool
        Not settled by the end of the run, or not finite.
    """

    settle_time_s: F64
    overshoot_pct: F64
    peak_error_rad: F64
    amplifier_saturation_s: F64
    integral_saturation_s: F64
    power_saturation_s: F64
    diverged: NDArray[np.bool_]

    def column(self, name: str) -> F64:
        """The array of figure ``name`` (:data:`METRICS`)."""
        out: F64 = getattr(self, name)
        return out

    @staticmethod
    def concat(parts: Sequence[SetMetrics]) -> SetMetrics:
        """The figures of several chunks, in order."""
        names = [*METRICS, 'diverged']
        return SetMetrics(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in names})


def _coef(loops: Sequence[LoopParams], fn: object) -> F64:
    return np.array([fn(p) for p in loops], dtype=np.float64)  # type: ignore[operator]


def _structure(p: LoopParams) -> tuple[object, ...]:
    d = p.derivative
    return (p.sample_period, d.kind, d.lead_stages, p.discretization, p.computation_delay)


def simulate_sets(
    loops: Sequence[LoopParams],
    theta0: F64,
    omega0: F64,
    *,
    profile: Profile,
    duration: float,
    band: float = SETTLE_BAND,
) -> SetMetrics:
    """Simulate one trajectory per loop, all at once.

    Parameters
    ----------
    loops : sequence of LoopParams
        One loop per trajectory; they may differ in any real-valued parameter, not in the
        sample period, the derivative kind, the number of lead stages, the discretisation or
        the computation delay.
    theta0, omega0 : ndarray, shape (m,)
        Switch-on angle [rad] and rate [rad/s] of each trajectory.
    profile : Profile
        The reference (the same for every trajectory).
    duration : float
        Simulated time [s]; ``round(duration / h)`` samples.
    band : float
        Settling band [rad].

    Returns
    -------
    SetMetrics
    """
    check_positive('duration', duration)
    m = len(loops)
    th = np.array(theta0, dtype=np.float64, copy=True).ravel()
    om = np.array(omega0, dtype=np.float64, copy=True).ravel()
    if not m or th.shape != (m,) or om.shape != (m,):
        msg = f'{m} loops need {m} initial angles and rates (got {th.size}, {om.size})'
        raise ConfigError(msg)
    ref0 = loops[0]
    if any(_structure(p) != _structure(ref0) for p in loops):
        msg = (
            'the parameter sets of one batch must share sample_period, derivative, '
            'lead_stages, discretization and computation_delay'
        )
        raise ConfigError(msg)
    h = ref0.sample_period
    n = max(1, round(duration / h))
    d0 = ref0.derivative
    pd = d0.kind is DerivativeKind.IDEAL_PD
    kg = _coef(loops, lambda p: p.effective_kg)
    lim = _coef(loops, lambda p: p.amplifier.limit)
    td = _coef(loops, lambda p: p.derivative.td)
    nst = 0 if pd else d0.lead_stages
    if not pd:
        sts = [
            lead_stage(
                p.derivative.lead_a,
                p.derivative.lead_t,
                h,
                method=p.discretization,
                prewarp=p.prewarp_frequency,
            )
            for p in loops
        ]
        ad, bd = np.array([s.ad for s in sts]), np.array([s.bd for s in sts])
        cd, dd = np.array([s.cd for s in sts]), np.array([s.dd for s in sts])
    ics = [integral_coefficients(p) for p in loops]
    ff = np.array([c.feedthrough for c in ics])
    clamp = np.array([c.clamp for c in ics])
    lin_a, lin_b = np.array([c.lin_a for c in ics]), np.array([c.lin_b for c in ics])
    sat_a = np.array([c.sat_a for c in ics])
    b = _coef(loops, lambda p: p.plant.km_over_j)
    plim = _coef(loops, lambda p: p.plant.drive_limit)
    delay = ref0.computation_delay
    w = np.zeros((nst, m))
    u_c = np.zeros(m)
    pending = np.zeros(m)
    last_out = np.full(m, -1, dtype=np.int64)
    n_amp = np.zeros(m, dtype=np.int64)
    n_int = np.zeros(m, dtype=np.int64)
    n_pow = np.zeros(m, dtype=np.int64)
    ref_start, _, _ = profile.sample(0.0)
    e0 = th - ref_start
    sgn = np.sign(e0)
    peak = np.zeros(m)
    past = np.zeros(m)
    for k in range(n):
        ref, ref_rate, _ = profile.sample(k * h)
        e = th - ref
        out = np.abs(e) > band
        last_out[out] = k
        np.maximum(peak, np.abs(e), out=peak)
        np.maximum(past, -sgn * e, out=past)
        x = kg * e
        amp_sat = (x > lim) | (x < -lim)
        u_amp = np.clip(x, -lim, lim)
        if pd:
            u1 = np.where(amp_sat, u_amp, u_amp + td * kg * (om - ref_rate))
        else:
            v = u_amp
            for i in range(nst):
                y = cd * w[i] + dd * v
                w[i] = ad * w[i] + bd * v
                v = y
            u1 = v
        u2 = ff * u1 + u_c
        clamped = (u2 > clamp) | (u2 < -clamp)
        u2 = np.where(clamped, np.where(u2 > 0.0, clamp, -clamp), u2)
        u_c = np.where(clamped, sat_a * u_c + (1.0 - sat_a) * u2, lin_a * u_c + lin_b * u1)
        drive = -u2
        if delay:
            drive, pending = pending, drive
        u = np.clip(drive, -plim, plim)
        n_amp += amp_sat
        n_int += clamped
        n_pow += u != drive
        acc = b * u
        th = th + h * om + 0.5 * h * h * acc
        om = om + h * acc
    ref, _, _ = profile.sample(n * h)
    e = th - ref
    last_out[np.abs(e) > band] = n
    finite = np.isfinite(th) & np.isfinite(om)
    converged = finite & (last_out < n)
    with np.errstate(divide='ignore', invalid='ignore'):
        overshoot = np.where(e0 != 0.0, 100.0 * past / np.abs(e0), np.nan)
    return SetMetrics(
        settle_time_s=np.where(converged, (last_out + 1) * h, np.nan),
        overshoot_pct=overshoot,
        peak_error_rad=np.where(finite, peak, np.inf),
        amplifier_saturation_s=(n_amp * h).astype(np.float64),
        integral_saturation_s=(n_int * h).astype(np.float64),
        power_saturation_s=(n_pow * h).astype(np.float64),
        diverged=~converged,
    )
