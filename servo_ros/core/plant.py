"""The turntable: a double integrator behind a saturating power stage (Wang 1979 eq. (2)-(3))."""

from __future__ import annotations

from dataclasses import dataclass

from servo_ros.core.params import PlantParams
from servo_ros.errors import check_finite, check_positive

__all__ = ['Plant', 'PlantState']


@dataclass(frozen=True)
class PlantState:
    """Table state.

    Attributes
    ----------
    theta : float
        Angle [rad].
    omega : float
        Rate [rad/s].
    """

    theta: float = 0.0
    omega: float = 0.0

    def __post_init__(self) -> None:
        check_finite('theta', self.theta)
        check_finite('omega', self.omega)


class Plant:
    """Exact sampled turntable for a drive held over each sample.

    Parameters
    ----------
    params : PlantParams
        Gain and power-stage limit.
    sample_period : float
        Integration step h [s].
    state : PlantState
        Initial state.

    Notes
    -----
    For a held applied drive ``u`` the double integrator ``theta'' = (Km/J) u`` is integrated
    exactly: ``theta+ = theta + h omega + h^2/2 b u``, ``omega+ = omega + h b u``.
    The applied drive is the command clipped at ``+-drive_limit`` (power-stage saturation).
    """

    def __init__(self, params: PlantParams, sample_period: float, state: PlantState) -> None:
        self.params = params
        self._h = check_positive('sample_period', sample_period)
        self._b = params.km_over_j
        self._lim = params.drive_limit
        self.theta = state.theta
        self.omega = state.omega

    def saturate(self, drive: float) -> float:
        """Applied drive after the power stage [V]."""
        lim = self._lim
        return lim if drive > lim else (-lim if drive < -lim else drive)

    def step(self, drive: float) -> float:
        """Hold ``drive`` [V] for one sample and return the applied (saturated) drive [V]."""
        u = self.saturate(drive)
        h = self._h
        acc = self._b * u
        self.theta = self.theta + h * self.omega + 0.5 * h * h * acc
        self.omega = self.omega + h * acc
        return u

    @property
    def state(self) -> PlantState:
        """Current state."""
        return PlantState(self.theta, self.omega)
