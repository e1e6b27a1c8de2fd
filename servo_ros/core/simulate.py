"""Offline simulation of the sampled loop: the same Controller and Plant code the nodes run."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.controller import Controller
from servo_ros.core.loop import X2_SCALE
from servo_ros.core.params import LoopParams
from servo_ros.core.plant import Plant, PlantState
from servo_ros.core.reference import Profile
from servo_ros.errors import check_positive

__all__ = ['ARCSEC', 'SETTLE_BAND', 'Trajectory', 'settle_time', 'simulate']

ARCSEC = math.pi / (180.0 * 3600.0)
"""One arc second [rad]."""

SETTLE_BAND = ARCSEC
"""Settling band of ``|theta - theta_ref|`` [rad] (1 arcsec)."""

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Trajectory:
    """A simulated run, one row per sample ``k`` at ``t = k h``.

    Attributes
    ----------
    t : ndarray
        Sample times [s].
    theta, omega : ndarray
        Table angle [rad] and rate [rad/s] at the sample (what the plant publishes).
    theta_ref : ndarray
        Reference [rad].
    drive, applied : ndarray
        Commanded drive and the drive the power stage applied over the next sample [V].
    u_amp, u1, u2, u_c : ndarray
        Controller signals [V] at the sample (``u_c`` before the update).
    lead : ndarray, shape (N, n)
        Lead-stage states [V].
    amp_sat, int_sat, power_sat : ndarray of bool
        Saturation per stage.
    x : ndarray, shape (N, n_states)
        Analysis coordinates (Wang 1979 eq. (13)) in error form: ``x1 = Kg (theta - theta_ref)``,
        ``x2 = 10 (omega - omega_ref)``.
    """

    t: F64
    theta: F64
    omega: F64
    theta_ref: F64
    drive: F64
    applied: F64
    u_amp: F64
    u1: F64
    u2: F64
    u_c: F64
    lead: F64
    amp_sat: NDArray[np.bool_]
    int_sat: NDArray[np.bool_]
    power_sat: NDArray[np.bool_]
    x: F64

    @property
    def error(self) -> F64:
        """Tracking error ``theta - theta_ref`` [rad]."""
        out: F64 = self.theta - self.theta_ref
        return out

    @property
    def steps(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    def saturation_events(self) -> dict[str, int]:
        """Number of times each stage enters saturation."""
        out: dict[str, int] = {}
        for name, flags in (
            ('amplifier', self.amp_sat),
            ('integral', self.int_sat),
            ('power', self.power_sat),
        ):
            f = flags.astype(np.int8)
            out[name] = int(np.count_nonzero(np.diff(f, prepend=0) == 1))
        return out

    def saturated_samples(self) -> dict[str, int]:
        """Number of samples each stage is saturated."""
        return {
            'amplifier': int(np.count_nonzero(self.amp_sat)),
            'integral': int(np.count_nonzero(self.int_sat)),
            'power': int(np.count_nonzero(self.power_sat)),
        }


def settle_time(t: F64, error: F64, *, band: float = SETTLE_BAND) -> float | None:
    """Time after which ``|error| <= band`` holds to the end [s], or None if it never does.

    A run that ends outside the band has not settled.  A run that starts inside and
    stays inside settles at ``t[0]``.
    """
    out = np.abs(error) > band
    if not np.all(np.isfinite(error)) or out[-1]:
        return None
    idx = np.nonzero(out)[0]
    if idx.size == 0:
        return float(t[0])
    return float(t[idx[-1] + 1])


def simulate(
    params: LoopParams,
    *,
    theta0: float,
    omega0: float = 0.0,
    profile: Profile | None = None,
    duration: float,
) -> Trajectory:
    """Run the sampled loop offline.

    Parameters
    ----------
    params : LoopParams
        The loop.
    theta0, omega0 : float
        Switch-on state [rad], [rad/s].
    profile : Profile, optional
        Reference; hold at 0 by default.
    duration : float
        Simulated time [s]; ``round(duration/h)`` samples are produced.

    Notes
    -----
    Step k: the plant state at ``t_k`` goes to the controller with the reference at
    ``t_k``; the command is held over ``[t_k, t_k+1)`` (lockstep protocol of the nodes).
    """
    check_positive('duration', duration)
    h = params.sample_period
    n = max(1, round(duration / h))
    prof = profile if profile is not None else Profile()
    ctl = Controller(params)
    plant = Plant(params.plant, h, PlantState(theta0, omega0))
    nl = params.derivative.n_states
    cols = np.empty((n, 11))
    lead = np.zeros((n, nl))
    flags = np.zeros((n, 3), dtype=bool)
    for k in range(n):
        t = k * h
        ref, ref_rate, _ = prof.sample(t)
        th, om = plant.theta, plant.omega
        out = ctl.step(th - ref, om - ref_rate)
        applied = plant.step(out.drive)
        cols[k] = (
            t,
            th,
            om,
            ref,
            out.drive,
            applied,
            out.u_amp,
            out.u1,
            out.u2,
            out.u_c,
            ref_rate,
        )
        if nl:
            lead[k] = out.lead
        flags[k] = (out.amp_saturated, out.integral_clamped, applied != out.drive)
    x = np.empty((n, 3 + nl))
    x[:, 0] = params.effective_kg * (cols[:, 1] - cols[:, 3])
    x[:, 1] = X2_SCALE * (cols[:, 2] - cols[:, 10])
    x[:, 2] = cols[:, 9]
    x[:, 3:] = lead
    return Trajectory(
        t=cols[:, 0].copy(),
        theta=cols[:, 1].copy(),
        omega=cols[:, 2].copy(),
        theta_ref=cols[:, 3].copy(),
        drive=cols[:, 4].copy(),
        applied=cols[:, 5].copy(),
        u_amp=cols[:, 6].copy(),
        u1=cols[:, 7].copy(),
        u2=cols[:, 8].copy(),
        u_c=cols[:, 9].copy(),
        lead=lead,
        amp_sat=flags[:, 0].copy(),
        int_sat=flags[:, 1].copy(),
        power_sat=flags[:, 2].copy(),
        x=x,
    )
