"""The sampled controller chain of Wang 1979 Fig. 1: amplifier, derivative and integral correction.

The chain runs on plain floats: it is the per-sample hot path of the controller node and of
``simulate``, and both call exactly this code, so a lockstep ROS run reproduces ``simulate``
bit for bit.  The vectorised twin for many trajectories lives in :mod:`servo_ros.core.batch`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from servo_ros.core.discretize import StageCoefficients, lead_stage
from servo_ros.core.params import DerivativeKind, IntegralForm, LoopParams

__all__ = [
    'Controller',
    'ControllerOutput',
    'IntegralCoefficients',
    'StepValues',
    'integral_coefficients',
]


@dataclass(frozen=True)
class IntegralCoefficients:
    """Mode-wise exact update of the integral-correction capacitor for a held input.

    Linear mode: ``u_c+ = lin_a u_c + lin_b u1``.  Clamped at ``+-clamp``:
    ``u_c+ = sat_a u_c + (1 - sat_a) (+-clamp)`` (Wang 1979 eq. (6)).
    """

    feedthrough: float
    clamp: float
    lin_a: float
    lin_b: float
    sat_a: float


def integral_coefficients(params: LoopParams) -> IntegralCoefficients:
    """Exact per-mode discretisation of Wang 1979 eq. (4)-(6) for the loop's allocation.

    Notes
    -----
    Full form: ``tau_p du_c/dt = K (1 - tau_z/tau_p) u1 - u_c`` so that
    ``u2 = (K tau_z/tau_p) u1 + u_c`` realises ``G(s) = K (tau_z s + 1)/(tau_p s + 1)``.
    R3 neglected: ``du_c/dt = u1/(R1 C)`` with ``R1 C = tau_p/K`` (eq. (4)).
    Clamped: ``R2 C du_c/dt = +-clamp - u_c`` with ``R2 C = tau_z`` (eq. (6)).
    """
    ip = params.effective_integral
    h = params.sample_period
    if ip.form is IntegralForm.FULL:
        alpha = math.exp(-h / ip.tau_pole)
        lin_a = alpha
        lin_b = (1.0 - alpha) * ip.gain * (1.0 - ip.tau_zero / ip.tau_pole)
    else:
        lin_a = 1.0
        lin_b = h / ip.r1c
    return IntegralCoefficients(
        feedthrough=ip.feedthrough,
        clamp=ip.clamp,
        lin_a=lin_a,
        lin_b=lin_b,
        sat_a=math.exp(-h / ip.tau_zero),
    )


StepValues = tuple[float, float, float, float, float, tuple[float, ...], bool, bool]
"""``(drive, u_amp, u1, u2, u_c, lead, amp_saturated, integral_clamped)``:
:meth:`Controller.step_values`."""


@dataclass(frozen=True)
class ControllerOutput:
    """One controller sample.

    Attributes
    ----------
    drive : float
        Drive voltage sent to the power stage [V] (``-u2``, delayed one sample if configured).
    u_amp : float
        Amplifier output ``sat(Kg delta)`` [V].
    u1 : float
        Derivative-correction output [V].
    u2 : float
        Integral-correction output [V] (after its clamp).
    u_c : float
        Integral capacitor voltage at this sample, before the update [V].
    lead : tuple of float
        Physical lead-stage states ``q_i`` at this sample [V].
    amp_saturated, integral_clamped : bool
        Which stages saturate in this sample.
    """

    drive: float
    u_amp: float
    u1: float
    u2: float
    u_c: float
    lead: tuple[float, ...]
    amp_saturated: bool
    integral_clamped: bool


class Controller:
    """Stateful sampled controller.  Call :meth:`step` once per sample.

    Parameters
    ----------
    params : LoopParams
        The loop (allocation, blocks, sampling).
    """

    def __init__(self, params: LoopParams) -> None:
        self._params = params
        self._configure(params)
        self._u_c = 0.0
        self._w = [0.0] * len(self._stages)
        self._pending = 0.0
        self._last_amp = 0.0

    def _configure(self, params: LoopParams) -> None:
        d = params.derivative
        self._kg = params.effective_kg
        self._amp_limit = params.amplifier.limit
        self._pd = d.kind is DerivativeKind.IDEAL_PD
        self._td = d.td
        self._a = d.lead_a
        stages: list[StageCoefficients] = []
        if not self._pd:
            st = lead_stage(
                d.lead_a,
                d.lead_t,
                params.sample_period,
                method=params.discretization,
                prewarp=params.prewarp_frequency,
            )
            stages = [st] * d.lead_stages
        self._stages = tuple(stages)
        self._ic = integral_coefficients(params)
        self._delay = params.computation_delay

    @property
    def params(self) -> LoopParams:
        """The parameters in force."""
        return self._params

    @property
    def u_c(self) -> float:
        """Integral capacitor voltage [V]."""
        return self._u_c

    def lead_states(self, v_in: float) -> tuple[float, ...]:
        """Physical lead-stage states for the stage input ``v_in`` [V] at this sample."""
        out: list[float] = []
        v = v_in
        for st, w in zip(self._stages, self._w, strict=True):
            y = st.cd * w + st.dd * v
            out.append((y - self._a * v) / (1.0 - self._a))
            v = y
        return tuple(out)

    def set_state(self, *, u_c: float, lead: tuple[float, ...], u_amp: float) -> None:
        """Set the physical state (capacitor and lead-stage voltages) [V].

        ``u_amp`` is the amplifier output the lead states refer to; the discrete states are
        reconstructed so that the physical states hold exactly.
        """
        if len(lead) != len(self._stages):
            msg = f'lead state has {len(lead)} values, the controller has {len(self._stages)}'
            raise ValueError(msg)
        self._u_c = float(u_c)
        v = u_amp
        w_new: list[float] = []
        for st, q in zip(self._stages, lead, strict=True):
            y = self._a * v + (1.0 - self._a) * q
            w_new.append((y - st.dd * v) / st.cd)
            v = y
        self._w = w_new

    def reconfigure(self, params: LoopParams) -> None:
        """Switch to new parameters bumplessly: the physical states are carried over.

        The capacitor voltage and every lead-stage voltage keep their values; only the
        coefficients change, so no output jump comes from the internal state.
        """
        v = self._last_amp
        lead = self.lead_states(v)
        self._params = params
        self._configure(params)
        if len(lead) != len(self._stages):
            lead = (v,) * len(self._stages)
        self.set_state(u_c=self._u_c, lead=lead, u_amp=v)

    def step(self, delta: float, delta_rate: float = 0.0) -> ControllerOutput:
        """Advance one sample.

        Parameters
        ----------
        delta : float
            Misalignment ``theta - theta_ref`` [rad].
        delta_rate : float
            Its rate ``theta' - theta_ref'`` [rad/s]; used by the ideal PD only.

        Returns
        -------
        ControllerOutput
            Drive and internal signals of this sample.
        """
        return ControllerOutput(*self.step_values(delta, delta_rate))

    def step_values(self, delta: float, delta_rate: float = 0.0) -> StepValues:
        """:meth:`step` as a plain tuple, in the field order of :class:`ControllerOutput`.

        The same computation (``step`` is this plus the record); for a caller that runs it
        once per sample and wants no record object (the controller node: ~1.5 us less).
        """
        x = self._kg * delta
        lim = self._amp_limit
        amp_sat = x > lim or x < -lim
        u_amp = lim if x > lim else (-lim if x < -lim else x)
        self._last_amp = u_amp
        if self._pd:
            u1 = u_amp if amp_sat else u_amp + self._td * self._kg * delta_rate
            lead: tuple[float, ...] = ()
        else:
            v = u_amp
            a = self._a
            q_out: list[float] = []
            w = self._w
            for i, st in enumerate(self._stages):
                wi = w[i]
                y = st.cd * wi + st.dd * v
                q_out.append((y - a * v) / (1.0 - a))
                w[i] = st.ad * wi + st.bd * v
                v = y
            u1 = v
            lead = tuple(q_out)
        ic = self._ic
        u_c = self._u_c
        u2 = ic.feedthrough * u1 + u_c
        c = ic.clamp
        if u2 > c or u2 < -c:
            u2 = c if u2 > 0.0 else -c
            self._u_c = ic.sat_a * u_c + (1.0 - ic.sat_a) * u2
            clamped = True
        else:
            self._u_c = ic.lin_a * u_c + ic.lin_b * u1
            clamped = False
        drive = -u2
        if self._delay:
            drive, self._pending = self._pending, drive
        return drive, u_amp, u1, u2, u_c, lead, amp_sat, clamped
