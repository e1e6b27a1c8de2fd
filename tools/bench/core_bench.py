"""Core speed: offline ``simulate``, and batch simulation against ``solve_ivp`` per trajectory.

Two comparisons, each timing ours on every initial condition and ``scipy.integrate.solve_ivp``
(RK45) on an evenly spread sample of them, extrapolated linearly to all:

* **Sampled loop** (the headline ``batch_speedup_vs_solve_ivp``):
  :func:`servo_ros.core.batch.simulate_batch` against the *same sampled-data system*
  integrated per trajectory, the discrete :class:`~servo_ros.core.controller.Controller`
  stepped once per sample and the plant ODE ``theta'' = (Km/J) sat(drive)`` integrated by
  ``solve_ivp`` across each sample interval with the held drive (``t_eval`` at the sample
  end), i.e. ``solve_ivp`` replaces the exact ZOH plant update of Wang 1979 eq. (2)-(3).
* **Continuous switched model** (``field_speedup_vs_solve_ivp``): fixed-step RK4 of
  :meth:`~servo_ros.core.loop.LoopModel.field` (:func:`servo_ros.core.batch.integrate_field`)
  against ``solve_ivp`` on the same field over the whole horizon.

The initial conditions are those of the region-of-attraction sweep (``servo-ros region``):
``|theta0| <= 2 deg``, ``|omega0| <= 40 deg/s``, drawn uniformly with a fixed seed.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from servo_ros.core.batch import integrate_field, simulate_batch
from servo_ros.core.config import load_scenario
from servo_ros.core.controller import Controller
from servo_ros.core.loop import X2_SCALE, LoopModel
from servo_ros.core.params import LoopParams
from servo_ros.core.simulate import ARCSEC, simulate
from servo_ros.errors import check_int_range, check_positive

__all__ = [
    'SAMPLED_ATOL',
    'SAMPLED_RTOL',
    'batch_vs_solve_ivp',
    'field_vs_solve_ivp',
    'initial_conditions',
    'simulate_speed',
]

F64 = NDArray[np.float64]

THETA_MAX = math.radians(2.0)
"""Half-width of the swept switch-on angles [rad] (``servo-ros region`` default)."""
OMEGA_MAX = math.radians(40.0)
"""Half-width of the swept switch-on rates [rad/s] (``servo-ros region`` default)."""
SAMPLED_RTOL = 1e-10
SAMPLED_ATOL = 1e-13
"""``solve_ivp`` tolerances of the sampled comparison (rtol, atol [rad, rad/s])."""
FIELD_RTOL = 1e-9
FIELD_ATOL = 1e-12
"""``solve_ivp`` tolerances of the continuous comparison (analysis coordinates)."""


def initial_conditions(m: int, *, seed: int = 0) -> tuple[F64, F64]:
    """``m`` switch-on states (theta0 [rad], omega0 [rad/s]), uniform in the sweep box."""
    check_int_range('m', m, 1, 10_000_000)
    rng = np.random.default_rng(seed)
    th = rng.uniform(-THETA_MAX, THETA_MAX, m)
    om = rng.uniform(-OMEGA_MAX, OMEGA_MAX, m)
    return th, om


def _sample_index(m: int, k: int) -> NDArray[np.int64]:
    return np.unique(np.linspace(0, m - 1, max(1, min(k, m))).round().astype(np.int64))


def simulate_speed(*, scenario: str = 'large_step', repeats: int = 5) -> dict[str, Any]:
    """Offline :func:`~servo_ros.core.simulate.simulate` steps/s on ``scenario``.

    Returns the best and the median of ``repeats`` runs of the full scenario.
    """
    check_int_range('repeats', repeats, 1, 1000)
    scn = load_scenario(scenario)
    rates: list[float] = []
    steps = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        tr = simulate(
            scn.loop,
            theta0=scn.theta0,
            omega0=scn.omega0,
            profile=scn.profile,
            duration=scn.duration,
        )
        dt = time.perf_counter() - t0
        steps = tr.steps
        rates.append(steps / dt)
    return {
        'scenario': scenario,
        'steps': steps,
        'repeats': repeats,
        'steps_per_s': float(np.median(rates)),
        'steps_per_s_best': max(rates),
        'us_per_step': 1e6 / float(np.median(rates)),
    }


def _rhs(t: float, y: F64, acc: float) -> tuple[float, float]:
    return (y[1], acc)


def _ivp_sampled(
    params: LoopParams, theta0: float, omega0: float, n: int, rtol: float, atol: float
) -> tuple[F64, F64, int, int]:
    """One trajectory: Controller per sample, plant across each sample by ``solve_ivp``.

    Returns theta and omega at ``t_0 .. t_n`` and the total RK45 steps and f-evaluations.
    """
    h = params.sample_period
    b = params.plant.km_over_j
    lim = params.plant.drive_limit
    ctl = Controller(params)
    th = np.empty(n + 1)
    om = np.empty(n + 1)
    y = np.array([theta0, omega0])
    nfev = 0
    span = (0.0, h)
    t_eval = (h,)
    for k in range(n):
        th[k], om[k] = y[0], y[1]
        out = ctl.step(float(y[0]), float(y[1]))  # regulation: theta_ref = 0
        d = out.drive
        u = lim if d > lim else (-lim if d < -lim else d)
        sol = solve_ivp(_rhs, span, y, t_eval=t_eval, args=(b * u,), rtol=rtol, atol=atol)
        nfev += sol.nfev
        y = sol.y[:, -1]
    th[n], om[n] = y[0], y[1]
    steps = (nfev - 2 * n) // 6  # RK45: 2 evaluations to start (f0, first h), 6 per step
    return th, om, steps, nfev


def batch_vs_solve_ivp(
    *,
    m: int,
    duration: float,
    sample: int,
    scenario: str = 'large_step',
    rtol: float = SAMPLED_RTOL,
    atol: float = SAMPLED_ATOL,
    seed: int = 0,
) -> dict[str, Any]:
    """Time ``simulate_batch`` on ``m`` starts against ``solve_ivp`` on ``sample`` of them.

    Parameters
    ----------
    m : int
        Initial conditions simulated by the batch.
    duration : float
        Horizon of every trajectory [s].
    sample : int
        Trajectories integrated with ``solve_ivp`` (evenly spread over the ``m``).
    rtol, atol : float
        ``solve_ivp`` tolerances [-], [rad and rad/s].

    Returns
    -------
    dict
        ``speedup`` (extrapolated solve_ivp time over the batch time), the timings, and
        ``agreement``: the largest ``|theta_batch - theta_ivp|`` over every sample of every
        sampled trajectory [rad] with its bound.

    Notes
    -----
    The agreement bound of one trajectory is the accumulated local-error allowance of the
    solver, ``sum_k s_k (atol + rtol max(|theta_k|, |theta_k+1|))`` with ``s_k`` RK45 steps in
    sample k.  For a held drive the sample ODE has a quadratic solution, which RK45 (order 5)
    integrates exactly, so the observed difference is rounding only.
    """
    check_positive('duration', duration)
    check_int_range('sample', sample, 1, m)
    params = load_scenario(scenario).loop
    th0, om0 = initial_conditions(m, seed=seed)
    t0 = time.perf_counter()
    res = simulate_batch(params, th0, om0, duration=duration)
    t_batch = time.perf_counter() - t0
    n = res.steps
    idx = _sample_index(m, sample)
    # the batch states at every sample of the sampled trajectories (same elementwise arithmetic)
    tr_th = np.empty((n + 1, idx.size))
    tr_om = np.empty((n + 1, idx.size))

    def trace(k: int, th: F64, om: F64) -> None:
        tr_th[k], tr_om[k] = th, om

    sub = simulate_batch(params, th0[idx], om0[idx], duration=duration, trace=trace)
    tr_th[n], tr_om[n] = sub.theta, sub.omega
    same = bool(np.array_equal(sub.theta, res.theta[idx]))
    t_ivp = 0.0
    max_th = max_om = 0.0
    worst_ratio = 0.0
    bound_min = math.inf
    steps = nfev = 0
    conv_agree = True
    for j, i in enumerate(idx):
        t1 = time.perf_counter()
        th, om, s, nf = _ivp_sampled(params, float(th0[i]), float(om0[i]), n, rtol, atol)
        t_ivp += time.perf_counter() - t1
        steps += s
        nfev += nf
        d_th = float(np.max(np.abs(th - tr_th[:, j])))
        d_om = float(np.max(np.abs(om - tr_om[:, j])))
        mag = np.maximum(np.abs(th[:-1]), np.abs(th[1:]))
        bound = float(np.sum((s / n) * (atol + rtol * mag)))
        max_th, max_om = max(max_th, d_th), max(max_om, d_om)
        bound_min = min(bound_min, bound)
        worst_ratio = max(worst_ratio, d_th / bound)
        # converged = finite and inside the settling band at the end (as simulate_batch)
        ivp_conv = bool(np.all(np.isfinite(th)) and abs(th[-1]) <= ARCSEC)
        at_edge = abs(abs(th[-1]) - ARCSEC) <= d_th
        conv_agree = conv_agree and (ivp_conv == bool(res.converged[i]) or at_edge)
    per_traj = t_ivp / idx.size
    t_ivp_all = per_traj * m
    return {
        'scenario': scenario,
        'trajectories': m,
        'duration_s': duration,
        'samples_per_trajectory': n,
        'batch_s': t_batch,
        'batch_ns_per_trajectory_sample': 1e9 * t_batch / (m * n),
        'batch_trajectory_samples_per_s': m * n / t_batch,
        'ivp_sample': int(idx.size),
        'ivp_s_per_trajectory': per_traj,
        'ivp_s_extrapolated': t_ivp_all,
        'ivp_method': 'RK45',
        'ivp_rtol': rtol,
        'ivp_atol': atol,
        'ivp_rk_steps_per_sample': steps / (idx.size * n),
        'ivp_fevals_per_sample': nfev / (idx.size * n),
        'speedup': t_ivp_all / t_batch,
        'converged_fraction': float(np.mean(res.converged)),
        'agreement': {
            'max_abs_theta_diff_rad': max_th,
            'max_abs_theta_diff_arcsec': max_th / ARCSEC,
            'max_abs_omega_diff_rad_s': max_om,
            'bound_rad': bound_min,
            'worst_diff_over_bound': worst_ratio,
            'converged_flags_agree': bool(conv_agree),
            'subset_batch_equals_full_batch': same,
            'holds': bool(worst_ratio <= 1.0 and conv_agree and same),
            'where': 'every sample t_0..t_n of every sampled trajectory',
        },
    }


def field_vs_solve_ivp(
    *,
    m: int,
    duration: float,
    sample: int,
    dt: float = 1e-3,
    scenario: str = 'large_step',
    rtol: float = FIELD_RTOL,
    atol: float = FIELD_ATOL,
    seed: int = 0,
) -> dict[str, Any]:
    """Batched RK4 of the continuous switched field against ``solve_ivp`` per trajectory.

    Returns the extrapolated speedup and the agreement of theta at the end of the horizon.
    The bound is ``2 |RK4(dt) - RK4(dt/2)|`` (a step-halving estimate of the RK4 error; the
    factor 2 covers orders 1 to 4) plus the solver allowance ``s (atol + rtol |x|)`` over its
    ``s`` steps.  The field is discontinuous where the integral stage clamps (the capacitor
    rate switches from the linear to the relaxing law), so both integrators are only first
    order there and the step-halving estimate is itself approximate.
    """
    check_positive('duration', duration)
    check_positive('dt', dt)
    check_int_range('sample', sample, 1, m)
    params = load_scenario(scenario).loop
    model = LoopModel(params)
    th0, om0 = initial_conditions(m, seed=seed)
    X0 = np.zeros((m, params.n_states))
    X0[:, 0] = params.effective_kg * th0
    X0[:, 1] = X2_SCALE * om0
    t0 = time.perf_counter()
    X, _ = integrate_field(model.field, X0, duration=duration, dt=dt)
    t_rk4 = time.perf_counter() - t0
    idx = _sample_index(m, sample)
    Xh, _ = integrate_field(model.field, X0[idx], duration=duration, dt=0.5 * dt)
    est = np.abs(X[idx] - Xh)

    def f(t: float, x: F64) -> F64:
        out: F64 = model.field(x[None, :])[0]
        return out

    t_ivp = 0.0
    worst = worst_all = 0.0
    max_th = 0.0
    nsteps = 0
    kg = params.effective_kg
    for j, i in enumerate(idx):
        t1 = time.perf_counter()
        sol = solve_ivp(f, (0.0, duration), X0[i], t_eval=(duration,), rtol=rtol, atol=atol)
        t_ivp += time.perf_counter() - t1
        x_ivp = sol.y[:, -1]
        s = max(1, (sol.nfev - 2) // 6)
        nsteps += s
        diff = np.abs(X[i] - x_ivp)
        bound = 2.0 * est[j] + s * (atol + rtol * np.abs(x_ivp))
        worst = max(worst, float(diff[0] / bound[0]))  # x1 = Kg theta
        worst_all = max(worst_all, float(np.max(diff) / np.max(bound)))
        max_th = max(max_th, float(diff[0]) / kg)
    per_traj = t_ivp / idx.size
    return {
        'trajectories': m,
        'duration_s': duration,
        'rk4_dt_s': dt,
        'rk4_s': t_rk4,
        'ivp_sample': int(idx.size),
        'ivp_s_per_trajectory': per_traj,
        'ivp_s_extrapolated': per_traj * m,
        'ivp_rtol': rtol,
        'ivp_atol': atol,
        'ivp_steps_per_trajectory': nsteps / idx.size,
        'speedup': per_traj * m / t_rk4,
        'agreement': {
            'max_abs_theta_diff_rad': max_th,
            'max_abs_theta_diff_arcsec': max_th / ARCSEC,
            'rk4_halving_estimate_theta_max_rad': float(np.max(est[:, 0])) / kg,
            'worst_diff_over_bound': worst,
            'worst_diff_over_bound_all_coordinates': worst_all,
            'holds': bool(worst <= 1.0),
            'where': 'theta at the end of the horizon (all coordinates: max-norm ratio)',
        },
    }
