"""Region of attraction by simulation, set beside the certified level c*.

Switch-on states ``(theta0, omega0)`` with the controller at rest form a plane of the state
space; the batch simulator runs every grid point at once and the result says how the
simulated region compares with the certified one: every start inside ``{V <= c*}`` must
converge (the theorem), and the smallest ``V`` of a start that does not converge bounds how
conservative c* is on that plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.batch import simulate_batch
from servo_ros.core.loop import X2_SCALE
from servo_ros.core.lyapunov import LyapunovFunction
from servo_ros.core.params import LoopParams
from servo_ros.errors import check_int_range, check_positive

__all__ = ['RoaMap', 'roa_map']

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class RoaMap:
    """Simulated region of attraction on the switch-on plane.

    Attributes
    ----------
    theta0, omega0 : ndarray, shape (k,)
        Grid axes [rad], [rad/s].
    converged : ndarray of bool, shape (len(omega0), len(theta0))
        Whether each start settled within 1 arcsec.
    V0 : ndarray, shape like ``converged``
        Lyapunov function at each start.
    c_star : float
        Certified level compared against.
    n_inside, n_inside_converged : int
        Starts with ``V0 <= c*`` and how many of them converged (must be equal).
    min_V0_diverged : float
        Smallest ``V0`` among starts that did not converge (inf if all converged).
    duration : float
        Simulated time per start [s].
    """

    theta0: F64
    omega0: F64
    converged: NDArray[np.bool_]
    V0: F64
    c_star: float
    n_inside: int
    n_inside_converged: int
    min_V0_diverged: float
    duration: float

    @property
    def fraction_converged(self) -> float:
        """Share of the grid that converged."""
        return float(np.mean(self.converged))

    @property
    def conservatism(self) -> float:
        """``min_V0_diverged / c*``: how much larger the simulated region is on this plane."""
        return self.min_V0_diverged / self.c_star if self.c_star > 0 else math.inf

    def to_dict(self) -> dict[str, object]:
        """JSON summary (the grid itself is left out)."""
        return {
            'theta0_range_rad': [float(self.theta0[0]), float(self.theta0[-1])],
            'omega0_range_rad_s': [float(self.omega0[0]), float(self.omega0[-1])],
            'grid': [int(self.omega0.size), int(self.theta0.size)],
            'fraction_converged': self.fraction_converged,
            'c_star': self.c_star,
            'n_inside': self.n_inside,
            'n_inside_converged': self.n_inside_converged,
            'min_V0_diverged': self.min_V0_diverged,
            'conservatism': self.conservatism,
            'duration_s': self.duration,
        }


def roa_map(
    params: LoopParams,
    lyap: LyapunovFunction,
    c_star: float,
    *,
    theta_max: float,
    omega_max: float,
    n: int = 41,
    duration: float = 5.0,
) -> RoaMap:
    """Simulate an ``n x n`` grid of switch-on states and compare with ``c*``.

    Parameters
    ----------
    params : LoopParams
        The loop.
    lyap : LyapunovFunction
        V in analysis coordinates of ``params``.
    c_star : float
        Its certified level.
    theta_max, omega_max : float
        Grid half-widths [rad], [rad/s].
    n : int
        Points per axis.
    duration : float
        Simulated time per start [s].
    """
    check_positive('theta_max', theta_max)
    check_positive('omega_max', omega_max)
    check_int_range('n', n, 2, 2001)
    th = np.linspace(-theta_max, theta_max, n)
    om = np.linspace(-omega_max, omega_max, n)
    TH, OM = np.meshgrid(th, om)
    res = simulate_batch(params, TH.ravel(), OM.ravel(), duration=duration)
    conv = res.converged.reshape(TH.shape)
    X0 = np.zeros((TH.size, params.n_states))
    X0[:, 0] = params.effective_kg * TH.ravel()
    X0[:, 1] = X2_SCALE * OM.ravel()
    V0 = lyap.V(X0).reshape(TH.shape)
    inside = c_star >= V0
    div = ~conv
    return RoaMap(
        theta0=th,
        omega0=om,
        converged=conv,
        V0=V0,
        c_star=float(c_star),
        n_inside=int(np.count_nonzero(inside)),
        n_inside_converged=int(np.count_nonzero(inside & conv)),
        min_V0_diverged=float(np.min(V0[div])) if np.any(div) else math.inf,
        duration=float(duration),
    )
