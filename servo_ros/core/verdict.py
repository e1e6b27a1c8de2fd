"""Whether a run did what it should: settled (regulation) or tracks within its bound.

One owner for the meaning of ``converged``: ``simulate``, ``run`` and ``check`` all judge a
trajectory here.

* A reference that holds still: the run converged when ``|theta - theta_ref|`` stays within
  :data:`~servo_ros.core.simulate.SETTLE_BAND` (1 arcsec) to the end (``settle_time``).
* A moving reference: the run converged when the error over the last interval ``l`` (seed
  002's ``tracking_period``) stays within the predicted steady-state error (Han 1999,
  ``predicted_max_error``) plus the allowance of :func:`transient_allowance`.

The allowance: a run starts from rest, so its error is the steady-state error plus a
transient of the sampled linear loop, ``e_tr(k) = c^T A^k x_tr(0)``.  Over the last interval
that transient is at most ``max_k ||A^k||_2 ||x_tr(0)||_2`` (``A`` the loop's transition
matrix, :func:`servo_ros.core.loop.discrete_closed_loop_matrix`; the norm, not the spectral
radius, because ``A`` is far from normal: ``||A^1000|| = 0.81`` against ``rho^1000 = 0.015``
for the default loop).  ``||x_tr(0)||`` is estimated by the largest error of the first
interval (the transient dominates there), so the allowance is an estimate, not a theorem;
it shrinks like ``||A^k||`` with the run length (default loop: 1e-2 of that error after 2 s,
3e-6 after 4 s), so a long run is judged against the bound itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.loop import discrete_closed_loop_matrix
from servo_ros.core.params import LoopParams
from servo_ros.core.simulate import ARCSEC, settle_time

__all__ = [
    'TrackingVerdict',
    'converged',
    'moving',
    'predicted_tracking_error',
    'scenario_converged',
    'tracking_summary',
    'tracking_verdict',
    'transient_allowance',
    'transient_gain',
]

F64 = NDArray[np.float64]


def moving(theta_ref: F64) -> bool:
    """Whether a sampled reference ``theta_ref`` [rad] ever changes (a tracking run)."""
    r = np.asarray(theta_ref, dtype=np.float64)
    return bool(r.size > 1 and np.nanmax(np.abs(np.diff(r))) > 0.0)


def transient_gain(loop: LoopParams, k0: int, k1: int) -> float:
    """``max ||A^k||_2`` over ``k0 <= k <= k1`` for the sampled loop's transition matrix [-].

    Parameters
    ----------
    loop : LoopParams
        The loop (its linear region).
    k0, k1 : int
        First and last sample of the interval (``0 <= k0 <= k1``).
    """
    a = discrete_closed_loop_matrix(loop)
    k0 = max(int(k0), 0)
    k1 = max(int(k1), k0)
    p = np.linalg.matrix_power(a, k0)
    worst = float(np.linalg.norm(p, 2))
    for _ in range(k0, k1):
        p = p @ a
        worst = max(worst, float(np.linalg.norm(p, 2)))
    return worst


def transient_allowance(loop: LoopParams, err: F64, k0: int, k1: int, first: int) -> float:
    """Estimated bound of the start-up transient over samples ``k0..k1`` [rad].

    Parameters
    ----------
    loop : LoopParams
        The loop.
    err : ndarray
        Error ``theta - theta_ref`` per sample [rad], from sample 0.
    k0, k1 : int
        The judged interval (samples).
    first : int
        Samples of the first interval, whose largest error stands for ``||x_tr(0)||``.
    """
    e = np.asarray(err, dtype=np.float64)
    head = e[: max(first, 1)]
    e1 = float(np.max(np.abs(head))) if head.size and np.all(np.isfinite(head)) else math.inf
    return e1 * transient_gain(loop, k0, k1)


@dataclass(frozen=True)
class TrackingVerdict:
    """A tracking run against its predicted steady-state error (all errors [rad]).

    Attributes
    ----------
    measured : float
        Largest ``|theta - theta_ref|`` over the last interval.
    predicted : float
        Han 1999 predicted steady-state error.
    allowance : float
        Start-up transient left in the interval (:func:`transient_allowance`).
    window_s : float
        Length of the judged interval [s].
    ok : bool
        ``measured <= predicted + allowance``.
    """

    measured: float
    predicted: float
    allowance: float
    window_s: float
    ok: bool

    @property
    def reason(self) -> str:
        """One line: measured against the bound and its allowance, in arcsec."""
        op = '<=' if self.ok else '>'
        return (
            f'steady-state error {self.measured / ARCSEC:.4g} arcsec {op} predicted '
            f'{self.predicted / ARCSEC:.4g} + transient allowance '
            f'{self.allowance / ARCSEC:.2g} arcsec (last {self.window_s:g} s)'
        )


def tracking_verdict(
    loop: LoopParams, err: F64, predicted: float, l: float
) -> TrackingVerdict | None:
    """Judge the last interval ``l`` [s] of a tracking error ``err`` [rad] (one per sample).

    Returns None when the run is shorter than ``l`` (nothing like a steady state).
    """
    e = np.asarray(err, dtype=np.float64)
    h = loop.sample_period
    n_win = round(l / h)
    if e.size < n_win + 1 or n_win < 1:
        return None
    k0 = e.size - 1 - n_win
    window = e[k0:]
    measured = float(np.max(np.abs(window))) if np.all(np.isfinite(window)) else math.inf
    allowance = transient_allowance(loop, e, k0, e.size - 1, n_win)
    ok = math.isfinite(measured) and measured <= predicted + allowance
    return TrackingVerdict(measured, float(predicted), allowance, n_win * h, ok)


def predicted_tracking_error(
    loop: LoopParams, sample: object, l: float, eps_r: float
) -> float | None:
    """Han 1999 predicted steady-state error [rad] of a reference on ``[0, l]``, or None.

    ``sample`` is the reference's ``sample(t) -> (theta, omega, acc)``
    (:class:`servo_ros.core.reference.Profile`); None when the method does not apply.
    """
    from servo_ros.core.analysis import closed_loop_response
    from servo_ros.core.tracking import tracking_spec
    from servo_ros.errors import ServoError

    fn = getattr(sample, 'sample', None)
    if fn is None:
        return None

    def r_of_t(t: F64) -> F64:
        ta = np.asarray(t, dtype=np.float64)
        flat = [float(fn(float(x))[0]) for x in ta.ravel()]
        return np.asarray(flat, dtype=np.float64).reshape(ta.shape)

    try:
        spec = tracking_spec(r_of_t, l, eps_r, lambda w: closed_loop_response(loop, w))
    except ServoError:
        return None
    v = float(spec.predicted_max_error)
    return v if math.isfinite(v) else None


def converged(
    loop: LoopParams,
    t: F64,
    err: F64,
    theta_ref: F64,
    *,
    profile: object,
    l: float,
    eps_r: float,
) -> tuple[bool, TrackingVerdict | None]:
    """``converged`` of a run summary and the tracking verdict (None for regulation).

    Regulation: settled within 1 arcsec to the end.  Tracking: :func:`tracking_verdict`
    against the Han 1999 prediction (False when no prediction applies or the run is
    shorter than ``l``).
    """
    if not moving(theta_ref):
        return settle_time(t, err) is not None, None
    pred = predicted_tracking_error(loop, profile, l, eps_r)
    if pred is None:
        return False, None
    v = tracking_verdict(loop, err, pred, l)
    return (v is not None and v.ok), v


def scenario_converged(
    scenario: object, t: F64, err: F64, theta_ref: F64
) -> tuple[bool, TrackingVerdict | None]:
    """:func:`converged` with the loop, reference and Han 1999 settings of a scenario
    (:class:`servo_ros.core.config.Scenario`)."""
    from servo_ros.core.config import Scenario

    assert isinstance(scenario, Scenario)
    ref = scenario.values['reference']
    l, eps_r = ref['tracking_period'], ref['tracking_eps_r']
    assert isinstance(l, int | float) and isinstance(eps_r, int | float)
    return converged(
        scenario.loop,
        t,
        err,
        theta_ref,
        profile=scenario.profile,
        l=float(l),
        eps_r=float(eps_r),
    )


def tracking_summary(v: TrackingVerdict) -> dict[str, object]:
    """Summary keys of a tracking verdict [arcsec]."""
    return {
        'tracking_error_arcsec': v.measured / ARCSEC,
        'tracking_bound_arcsec': v.predicted / ARCSEC,
        'tracking_allowance_arcsec': v.allowance / ARCSEC,
    }
