"""Many trajectories at once: the sampled loop and the continuous switched model, vectorised.

Nothing here loops over trajectories in Python; the per-sample work is a handful of numpy
operations on arrays of all initial conditions.  :func:`simulate_batch` is the vectorised
twin of :class:`~servo_ros.core.controller.Controller` plus :class:`~servo_ros.core.plant.Plant`
(tested to agree with it), and :func:`integrate_field` is a fixed-step RK4 of
:meth:`~servo_ros.core.loop.LoopModel.field`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.controller import integral_coefficients
from servo_ros.core.discretize import lead_stage
from servo_ros.core.params import DerivativeKind, LoopParams
from servo_ros.core.simulate import SETTLE_BAND
from servo_ros.errors import ConfigError, check_positive

__all__ = ['BatchResult', 'integrate_field', 'simulate_batch']

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class BatchResult:
    """Outcome of many sampled-loop runs (regulation to theta_ref = 0).

    Attributes
    ----------
    theta0, omega0 : ndarray
        Initial conditions [rad], [rad/s].
    theta, omega : ndarray
        Final state [rad], [rad/s].
    settle_time : ndarray
        Time after which ``|theta| <= band`` held to the end [s]; NaN if not settled.
    converged : ndarray of bool
        Settled before the end and finite.
    max_abs_theta : ndarray
        Largest ``|theta|`` seen [rad].
    steps : int
        Samples simulated.
    """

    theta0: F64
    omega0: F64
    theta: F64
    omega: F64
    settle_time: F64
    converged: NDArray[np.bool_]
    max_abs_theta: F64
    steps: int


def simulate_batch(
    params: LoopParams,
    theta0: F64,
    omega0: F64,
    *,
    duration: float,
    band: float = SETTLE_BAND,
    trace: Callable[[int, F64, F64], None] | None = None,
) -> BatchResult:
    """Simulate the sampled loop from many switch-on states at once.

    Parameters
    ----------
    params : LoopParams
        The loop.
    theta0, omega0 : ndarray, shape (m,)
        Switch-on angles [rad] and rates [rad/s].
    duration : float
        Simulated time [s].
    band : float
        Settling band [rad].
    trace : callable, optional
        ``trace(k, theta, omega)`` called at every sample with the states at ``t_k``.

    Notes
    -----
    Same arithmetic, in the same order, as ``Controller.step`` and ``Plant.step``.
    """
    check_positive('duration', duration)
    th = np.array(theta0, dtype=np.float64, copy=True).ravel()
    om = np.array(omega0, dtype=np.float64, copy=True).ravel()
    if th.shape != om.shape:
        msg = f'theta0 has {th.size} values but omega0 has {om.size}'
        raise ConfigError(msg)
    h = params.sample_period
    n = max(1, round(duration / h))
    m = th.size
    kg = params.effective_kg
    lim = params.amplifier.limit
    d = params.derivative
    pd = d.kind is DerivativeKind.IDEAL_PD
    st = None
    if not pd:
        st = lead_stage(
            d.lead_a, d.lead_t, h, method=params.discretization, prewarp=params.prewarp_frequency
        )
    ic = integral_coefficients(params)
    w = np.zeros((d.lead_stages if not pd else 0, m))
    u_c = np.zeros(m)
    pending = np.zeros(m)
    b = params.plant.km_over_j
    plim = params.plant.drive_limit
    last_out = np.full(m, -1, dtype=np.int64)
    max_abs = np.abs(th)
    for k in range(n):
        if trace is not None:
            trace(k, th, om)
        out = np.abs(th) > band
        last_out[out] = k
        np.maximum(max_abs, np.abs(th), out=max_abs)
        x = kg * th
        amp_sat = (x > lim) | (x < -lim)
        u_amp = np.clip(x, -lim, lim)
        if pd:
            u1 = np.where(amp_sat, u_amp, u_amp + d.td * kg * om)
        else:
            assert st is not None
            v = u_amp
            for i in range(w.shape[0]):
                y = st.cd * w[i] + st.dd * v
                w[i] = st.ad * w[i] + st.bd * v
                v = y
            u1 = v
        u2 = ic.feedthrough * u1 + u_c
        clamped = (u2 > ic.clamp) | (u2 < -ic.clamp)
        u2 = np.where(clamped, np.where(u2 > 0.0, ic.clamp, -ic.clamp), u2)
        u_c = np.where(
            clamped, ic.sat_a * u_c + (1.0 - ic.sat_a) * u2, ic.lin_a * u_c + ic.lin_b * u1
        )
        drive = -u2
        if params.computation_delay:
            drive, pending = pending, drive
        u = np.clip(drive, -plim, plim)
        acc = b * u
        th = th + h * om + 0.5 * h * h * acc
        om = om + h * acc
    out = np.abs(th) > band
    last_out[out] = n
    finite = np.isfinite(th) & np.isfinite(om)
    converged = finite & (last_out < n)
    settle = np.where(converged, (last_out + 1) * h, np.nan)
    return BatchResult(
        theta0=np.asarray(theta0, dtype=np.float64).ravel(),
        omega0=np.asarray(omega0, dtype=np.float64).ravel(),
        theta=th,
        omega=om,
        settle_time=settle,
        converged=converged,
        max_abs_theta=max_abs,
        steps=n,
    )


def integrate_field(
    field: Callable[[F64], F64],
    X0: F64,
    *,
    duration: float,
    dt: float,
    every: int = 0,
) -> tuple[F64, F64 | None]:
    """Fixed-step classical RK4 of ``dx/dt = field(x)`` for many states at once.

    Parameters
    ----------
    field : callable
        Vectorised field, (m, n) -> (m, n).
    X0 : ndarray, shape (m, n)
        Initial states.
    duration, dt : float
        Horizon and step [s].
    every : int
        If > 0, also return the states every ``every`` steps, shape (k, m, n).

    Returns
    -------
    (X_final, history or None)

    Notes
    -----
    The field is only piecewise smooth (saturations), so RK4 is first-order accurate across a
    switching surface; choose ``dt`` small against the loop's time constants.
    """
    check_positive('duration', duration)
    check_positive('dt', dt)
    X = np.array(X0, dtype=np.float64, copy=True)
    n = max(1, round(duration / dt))
    hist: list[F64] = []
    for k in range(n):
        if every and k % every == 0:
            hist.append(X.copy())
        k1 = field(X)
        k2 = field(X + 0.5 * dt * k1)
        k3 = field(X + 0.5 * dt * k2)
        k4 = field(X + dt * k3)
        X = X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if every:
        hist.append(X.copy())
        return X, np.stack(hist)
    return X, None
