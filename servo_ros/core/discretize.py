"""Discretisation of the controller's linear first-order blocks.

Every block of the controller chain is first order, so each is discretised on its own and
the chain keeps a physical state per block (a capacitor voltage [V]).  A lead stage
``(1 + a T s)/(1 + T s)`` is realised as ``T q' = v_in - q``, ``v_out = a v_in + (1 - a) q``.

These coefficients feed the per-sample path (the controller that ``simulate`` and the nodes
run, bit for bit alike), so they are computed here and not by python-control's
``c2d(ss, h, 'tustin', prewarp_frequency=w)`` or ``c2d(ss, h, 'zoh')``: those agree to an ulp
but not bit for bit (Tustin differs in the last bit for 2 of 301 random stages, ZOH, through
a matrix exponential, for most), and ``tests/core/test_discretize.py`` checks the agreement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from servo_ros.core.params import Discretization
from servo_ros.errors import check_positive, check_range

__all__ = ['StageCoefficients', 'lead_stage', 'prewarped_step']


@dataclass(frozen=True)
class StageCoefficients:
    """Discrete first-order block ``w+ = ad w + bd v``, ``y = cd w + dd v``.

    The physical stage state (the capacitor voltage) at the sample instant is
    ``q = (y - a v)/(1 - a)`` for both methods; for ZOH it equals ``w``.
    """

    ad: float
    bd: float
    cd: float
    dd: float

    def dc_gain(self) -> float:
        """Static gain ``cd bd/(1 - ad) + dd`` [V/V]."""
        return self.cd * self.bd / (1.0 - self.ad) + self.dd


def prewarped_step(h: float, omega: float) -> float:
    """Prewarped step ``2 tan(omega h/2)/omega`` [s] of the Tustin map exact at ``omega``.

    Notes
    -----
    With ``s = (2/h_p) (z - 1)/(z + 1)`` the discrete frequency response equals the
    continuous one at ``omega`` exactly.
    """
    check_positive('sample_period', h)
    check_range('prewarp_frequency', omega, 0.0, math.pi / h, lo_open=True, hi_open=True)
    return 2.0 * math.tan(0.5 * omega * h) / omega


def lead_stage(
    a: float, t: float, h: float, *, method: Discretization, prewarp: float
) -> StageCoefficients:
    """Coefficients of one lead stage ``(1 + a T s)/(1 + T s)``.

    Parameters
    ----------
    a : float
        Stage ratio (> 1).
    t : float
        Stage time constant T [s].
    h : float
        Sample period [s].
    method : Discretization
        ZOH or prewarped Tustin.
    prewarp : float
        Prewarping frequency [rad/s] (Tustin only).

    Returns
    -------
    StageCoefficients
        For Tustin the realisation ``ad = (I - A h/2)^-1 (I + A h/2)``,
        ``bd = (I - A h/2)^-1 B h``, ``cd = C (I - A h/2)^-1``, ``dd = D + C bd/2``.
    """
    A = -1.0 / t
    B = 1.0 / t
    C = 1.0 - a
    D = a
    if method is Discretization.ZOH:
        ad = math.exp(A * h)
        return StageCoefficients(ad=ad, bd=1.0 - ad, cd=C, dd=D)
    hp = prewarped_step(h, prewarp)
    ima = 1.0 - 0.5 * A * hp
    bd = B * hp / ima
    return StageCoefficients(ad=(1.0 + 0.5 * A * hp) / ima, bd=bd, cd=C / ima, dd=D + 0.5 * C * bd)
