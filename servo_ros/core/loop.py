"""The closed loop as a continuous switched system and as a sampled linear system.

Analysis coordinates follow Wang 1979 eq. (13), generalised to the lead stages:

``x1 = Kg delta`` [V] (amplifier input, ``Kg`` after allocation), ``x2 = 10 omega`` [10 rad/s],
``x3 = u_c`` [V] (integral capacitor), ``x4.. = q_i`` [V] (lead-stage capacitors).

For the paper's loop (ideal PD, R3 neglected) the field reduces to eqs. (14)-(16) with their
coefficients unrounded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.controller import Controller
from servo_ros.core.params import DerivativeKind, IntegralForm, LoopParams
from servo_ros.core.plant import Plant, PlantState

__all__ = [
    'X2_SCALE',
    'LoopModel',
    'analysis_state',
    'discrete_closed_loop_matrix',
]

X2_SCALE = 10.0
"""``x2 = 10 theta'`` (Wang 1979 eq. (13))."""

F64 = NDArray[np.float64]
C128 = NDArray[np.complex128]


@dataclass(frozen=True)
class LoopModel:
    """Continuous-time model of the loop in analysis coordinates.

    Parameters
    ----------
    params : LoopParams
        The loop.
    """

    params: LoopParams

    @property
    def n(self) -> int:
        """State dimension."""
        return self.params.n_states

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the analysis coordinates."""
        k = self.params.derivative.n_states
        return ('x1_kg_delta', 'x2_10_omega', 'x3_u_c', *(f'q{i + 1}' for i in range(k)))

    def field(self, X: F64, *, linear: bool = False) -> F64:
        """The real switched vector field ``dx/dt = f(x)``, vectorised over rows.

        Parameters
        ----------
        X : ndarray, shape (m, n)
            States in analysis coordinates.
        linear : bool
            Ignore every saturation (the linear part of Wang 1979 eq. (17)).

        Returns
        -------
        ndarray, shape (m, n)
            Time derivatives [units of x per s].

        Notes
        -----
        Includes amplifier saturation (eq. (8)), the integral clamp with capacitor relaxation
        (eq. (6), (10)-(11)) and the power-stage limit.
        """
        p = self.params
        X = np.asarray(X, dtype=np.float64)
        x1, x2, x3 = X[:, 0], X[:, 1], X[:, 2]
        kg = p.effective_kg
        omega = x2 / X2_SCALE
        lim = p.amplifier.limit
        if linear:
            u_amp = x1
            amp_lin = np.ones_like(x1, dtype=bool)
        else:
            u_amp = np.clip(x1, -lim, lim)
            amp_lin = np.abs(x1) <= lim
        dX = np.empty_like(X)
        d = p.derivative
        if d.kind is DerivativeKind.IDEAL_PD:
            u1 = u_amp + np.where(amp_lin, d.td * kg * omega, 0.0)
        else:
            v = u_amp
            a, t = d.lead_a, d.lead_t
            for i in range(d.lead_stages):
                q = X[:, 3 + i]
                dX[:, 3 + i] = (v - q) / t
                v = a * v + (1.0 - a) * q
            u1 = v
        ip = p.effective_integral
        u2_lin = ip.feedthrough * u1 + x3
        if ip.form is IntegralForm.FULL:
            dx3_lin = (ip.gain * (1.0 - ip.tau_zero / ip.tau_pole) * u1 - x3) / ip.tau_pole
        else:
            dx3_lin = u1 / ip.r1c
        if linear:
            u2 = u2_lin
            dX[:, 2] = dx3_lin
            applied = -u2
        else:
            c = ip.clamp
            clamped = np.abs(u2_lin) > c
            u2 = np.where(clamped, np.sign(u2_lin) * c, u2_lin)
            dX[:, 2] = np.where(clamped, (u2 - x3) / ip.tau_zero, dx3_lin)
            applied = np.clip(-u2, -p.plant.drive_limit, p.plant.drive_limit)
        dX[:, 0] = kg * omega
        dX[:, 1] = X2_SCALE * p.plant.km_over_j * applied
        return dX

    def linear_matrix(self) -> F64:
        """The linear part A of the closed loop (Wang 1979 eq. (17), (28))."""
        eye = np.eye(self.n)
        return np.ascontiguousarray(self.field(eye, linear=True).T)

    def saturation_state(self, X: F64) -> dict[str, NDArray[np.bool_]]:
        """Which stages saturate at each state (rows of X)."""
        p = self.params
        X = np.asarray(X, dtype=np.float64)
        lim = p.amplifier.limit
        x1 = X[:, 0]
        u_amp = np.clip(x1, -lim, lim)
        amp_lin = np.abs(x1) <= lim
        d = p.derivative
        if d.kind is DerivativeKind.IDEAL_PD:
            u1 = u_amp + np.where(amp_lin, d.td * p.effective_kg * X[:, 1] / X2_SCALE, 0.0)
        else:
            v = u_amp
            for i in range(d.lead_stages):
                v = d.lead_a * v + (1.0 - d.lead_a) * X[:, 3 + i]
            u1 = v
        ip = p.effective_integral
        u2_lin = ip.feedthrough * u1 + X[:, 2]
        clamped = np.abs(u2_lin) > ip.clamp
        u2 = np.where(clamped, np.sign(u2_lin) * ip.clamp, u2_lin)
        return {
            'amplifier': ~amp_lin,
            'integral': clamped,
            'power': np.abs(u2) > p.plant.drive_limit,
        }


def analysis_state(
    params: LoopParams, *, delta: float, omega: float, u_c: float, lead: tuple[float, ...]
) -> F64:
    """Analysis coordinates from physical signals (Wang 1979 eq. (13)).

    Parameters
    ----------
    delta : float
        Misalignment ``theta - theta_ref`` [rad].
    omega : float
        Table rate [rad/s].
    u_c : float
        Integral capacitor voltage [V].
    lead : tuple of float
        Lead-stage capacitor voltages [V].
    """
    x = np.empty(3 + len(lead))
    x[0] = params.effective_kg * delta
    x[1] = X2_SCALE * omega
    x[2] = u_c
    x[3:] = lead
    return x


def discrete_closed_loop_matrix(params: LoopParams) -> F64:
    """Transition matrix of the sampled loop in its linear region.

    The sampled loop is exactly linear while nothing saturates, so each column is one
    step of the real :class:`Controller` and :class:`Plant` code from a small basis state.
    State order: ``theta, omega, u_c, w_1..w_n`` (discrete lead states) and the pending
    command when a computation delay is configured.
    """
    nl = params.derivative.n_states
    nd = 1 if params.computation_delay else 0
    n = 3 + nl + nd
    # small enough that no stage leaves its linear region (1e-6 V against 6 V and 10 V limits)
    scale = np.full(n, 1e-6)
    scale[0] = 1e-6 / params.effective_kg
    scale[1] = 1e-6 / params.effective_kg
    phi = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = scale[j]
        ctl = Controller(params)
        ctl._u_c = float(e[2])
        ctl._w = [float(v) for v in e[3 : 3 + nl]]
        if nd:
            ctl._pending = float(e[-1])
        plant = Plant(params.plant, params.sample_period, PlantState(float(e[0]), float(e[1])))
        out = ctl.step(plant.theta, plant.omega)
        plant.step(out.drive)
        col = np.empty(n)
        col[0], col[1], col[2] = plant.theta, plant.omega, ctl._u_c
        col[3 : 3 + nl] = ctl._w
        if nd:
            col[-1] = ctl._pending
        phi[:, j] = col / scale[j]
    return phi
