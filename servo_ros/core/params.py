"""Parameters of the turntable loop: plant, amplifier, corrections, sampling.

All values are frozen dataclasses validated on construction.  Signal conventions follow
Wang 1979: the controller works on the misalignment ``delta = theta - theta_ref`` and all its
internal voltages (``u1``, ``u_c``, ``u2``) carry the paper's signs; the real circuit inverts
once (Wang 1979, text after eq. (5)), so the drive sent to the plant is ``-u2`` and the plant
accelerates with ``+Km/J * drive``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

from servo_ros.errors import (
    ConfigError,
    check_finite,
    check_int_range,
    check_positive,
    check_range,
)

__all__ = [
    'Allocation',
    'AmplifierParams',
    'DerivativeKind',
    'DerivativeParams',
    'Discretization',
    'IntegralForm',
    'IntegralParams',
    'LoopParams',
    'PlantParams',
]


class Allocation(enum.Enum):
    """Where the loop gain sits (Wang 1979, section III)."""

    INTEGRAL_FIRST = 'integral_first'
    """The integral correction holds the static gain and saturates first (the paper's choice)."""
    CONVENTIONAL = 'conventional'
    """The signal amplifier holds the loop gain, the corrections have static gain 1."""


class IntegralForm(enum.Enum):
    """Model of the integral-correction circuit (Wang 1979, Fig. 2)."""

    R3_NEGLECTED = 'r3_neglected'
    """Eq. (4)-(5): ``du_c/dt = u1/(R1 C)``, ``u2 = (R2/R1) u1 + u_c``."""
    FULL = 'full'
    """The printed transfer function ``G(s) = K (tau_z s + 1)/(tau_p s + 1)``."""


class DerivativeKind(enum.Enum):
    """The derivative correction (block 4 of Wang 1979, Fig. 1)."""

    IDEAL_PD = 'ideal_pd'
    """Wang 1979 eq. (7): ``u1 = Kg (delta + Td d(delta)/dt)``, rate taken from the tachometer."""
    LEAD = 'lead'
    """n identical lead stages ``(1 + a T s)/(1 + T s)`` (Zhang et al. 2001, Theorem 1)."""


class Discretization(enum.Enum):
    """How the linear controller blocks are discretised."""

    TUSTIN = 'tustin'
    """Bilinear transform prewarped at the crossover frequency."""
    ZOH = 'zoh'
    """Zero-order-hold equivalent (exact for inputs held over the sample)."""


def _enum(kind: type[enum.Enum], name: str, value: object) -> None:
    if not isinstance(value, kind):
        allowed = ', '.join(repr(m.value) for m in kind)
        msg = f'parameter {name!r} = {value!r} is not one of {allowed}'
        raise ConfigError(msg)


@dataclass(frozen=True)
class PlantParams:
    """The turntable: a double integrator behind a saturating power stage (Wang 1979 eq. (2)-(3)).

    Parameters
    ----------
    km_over_j : float
        Torque constant over inertia ``Km/J`` [rad/(s^2 V)]; printed 0.46 in Wang 1979.
    drive_limit : float
        Power-stage saturation of the drive voltage [V].  The paper's power stage gives full
        torque at the 6 V clamp of the integral stage (2.76 rad/s^2, eq. (10)).
    """

    km_over_j: float = 0.46
    drive_limit: float = 6.0

    def __post_init__(self) -> None:
        check_positive('km_over_j', self.km_over_j)
        check_positive('drive_limit', self.drive_limit)

    @property
    def max_acceleration(self) -> float:
        """Acceleration at full drive [rad/s^2]."""
        return self.km_over_j * self.drive_limit


@dataclass(frozen=True)
class AmplifierParams:
    """Sensor plus signal amplifier (block 5): ``a = sat(Kg delta)``.

    Parameters
    ----------
    kg : float
        Gain [V/rad]; printed 356 V/rad = 1.73 mV/arcsec in Wang 1979 eq. (7).
    limit : float
        Linear range +-limit [V]; printed 10 V (Wang 1979 eq. (8)).
    """

    kg: float = 356.0
    limit: float = 10.0

    def __post_init__(self) -> None:
        check_positive('kg', self.kg)
        check_positive('amplifier_limit', self.limit)

    @property
    def linear_range_rad(self) -> float:
        """Largest misalignment that keeps the amplifier linear [rad] (Wang 1979 eq. (8))."""
        return self.limit / self.kg


@dataclass(frozen=True)
class DerivativeParams:
    """Derivative correction: the ideal PD or an n-stage identical lead.

    Parameters
    ----------
    kind : DerivativeKind
        Ideal PD (Wang 1979) or lead (Zhang et al. 2001).
    td : float
        PD time constant [s]; printed 0.1 s (Wang 1979 eq. (7)).  Used by the ideal PD only.
    lead_a : float
        Stage ratio ``a > 1`` of every lead stage.
    lead_t : float
        Stage time constant ``T`` [s]; the stage is ``(1 + a T s)/(1 + T s)``.
    lead_stages : int
        Number of identical stages n (1..12).
    """

    kind: DerivativeKind = DerivativeKind.LEAD
    td: float = 0.1
    lead_a: float = 2.0
    lead_t: float = 0.01
    lead_stages: int = 5

    def __post_init__(self) -> None:
        _enum(DerivativeKind, 'derivative', self.kind)
        check_positive('td', self.td)
        check_range('lead_a', self.lead_a, 1.0, 1e6, lo_open=True)
        check_positive('lead_t', self.lead_t)
        check_int_range('lead_stages', self.lead_stages, 1, 12)

    @property
    def n_states(self) -> int:
        """Number of controller states this correction adds."""
        return self.lead_stages if self.kind is DerivativeKind.LEAD else 0


@dataclass(frozen=True)
class IntegralParams:
    """Integral correction with its output clamp (block 3; Wang 1979 eq. (4)-(6)).

    ``G(s) = gain (tau_zero s + 1)/(tau_pole s + 1)``; for the printed circuit
    ``gain = 200``, ``tau_zero = R2 C = 0.22 s``, ``tau_pole = 22 s`` and
    ``R1 C = tau_pole/gain = 0.11 s``, ``R2/R1 = gain tau_zero/tau_pole = 2``.

    Parameters
    ----------
    gain : float
        Static gain K [V/V] (printed 200).
    tau_zero : float
        Zero time constant = R2 C [s] (printed 0.22 s); also the relaxation time constant of
        the capacitor while the output is clamped (eq. (6)).
    tau_pole : float
        Pole time constant [s] (printed 22 s); must exceed ``tau_zero``.
    clamp : float
        Output clamp +-clamp [V] (printed 6 V).
    form : IntegralForm
        R3 neglected (eq. (4)-(5)) or the full transfer function.
    """

    gain: float = 200.0
    tau_zero: float = 0.22
    tau_pole: float = 22.0
    clamp: float = 6.0
    form: IntegralForm = IntegralForm.FULL

    def __post_init__(self) -> None:
        check_positive('integral_gain', self.gain)
        check_positive('tau_zero', self.tau_zero)
        check_positive('tau_pole', self.tau_pole)
        check_positive('integral_clamp', self.clamp)
        _enum(IntegralForm, 'integral_form', self.form)
        if self.tau_pole <= self.tau_zero:
            msg = (
                f'parameter {"tau_pole"!r} = {self.tau_pole!r} is out of range: must be > '
                f'tau_zero = {self.tau_zero!r} (the stage is a lag)'
            )
            raise ConfigError(msg)

    @property
    def feedthrough(self) -> float:
        """High-frequency gain ``R2/R1 = K tau_zero/tau_pole`` (printed 2, eq. (5))."""
        return self.gain * self.tau_zero / self.tau_pole

    @property
    def r1c(self) -> float:
        """``R1 C = tau_pole/K`` [s] (printed 0.11 s, eq. (4))."""
        return self.tau_pole / self.gain


@dataclass(frozen=True)
class LoopParams:
    """The whole sampled loop.

    Parameters
    ----------
    plant, amplifier, derivative, integral
        The blocks of Wang 1979 Fig. 1.
    allocation : Allocation
        Integral-first (paper) or conventional.  Conventional moves the integral stage's
        static gain into the amplifier: amplifier ``kg * gain``, integral stage gain 1.
    sample_period : float
        Controller sample period h [s], default 1 ms.
    discretization : Discretization
        Method for the linear correction blocks.
    prewarp_frequency : float
        Tustin prewarping frequency [rad/s] (the design crossover).
    computation_delay : bool
        Apply each command one sample late (a one-sample computation delay).
    """

    plant: PlantParams = field(default_factory=PlantParams)
    amplifier: AmplifierParams = field(default_factory=AmplifierParams)
    derivative: DerivativeParams = field(default_factory=DerivativeParams)
    integral: IntegralParams = field(default_factory=IntegralParams)
    allocation: Allocation = Allocation.INTEGRAL_FIRST
    sample_period: float = 1e-3
    discretization: Discretization = Discretization.TUSTIN
    prewarp_frequency: float = 35.0
    computation_delay: bool = False

    def __post_init__(self) -> None:
        _enum(Allocation, 'allocation', self.allocation)
        _enum(Discretization, 'discretization', self.discretization)
        check_range('sample_period', self.sample_period, 1e-6, 1.0)
        check_positive('prewarp_frequency', self.prewarp_frequency)
        if self.prewarp_frequency * self.sample_period >= math.pi:
            msg = (
                f'parameter {"prewarp_frequency"!r} = {self.prewarp_frequency!r} is out of range: '
                f'must be < pi/sample_period = {math.pi / self.sample_period:g} rad/s'
            )
            raise ConfigError(msg)
        if not isinstance(self.computation_delay, bool):
            msg = f'parameter {"computation_delay"!r} = {self.computation_delay!r} must be a bool'
            raise ConfigError(msg)
        check_finite('sample_period', self.sample_period)

    @property
    def effective_kg(self) -> float:
        """Amplifier gain after allocation [V/rad]."""
        if self.allocation is Allocation.CONVENTIONAL:
            return self.amplifier.kg * self.integral.gain
        return self.amplifier.kg

    @property
    def effective_integral(self) -> IntegralParams:
        """Integral stage after allocation (static gain 1 when conventional)."""
        if self.allocation is Allocation.CONVENTIONAL:
            return replace(self.integral, gain=1.0)
        return self.integral

    @property
    def n_states(self) -> int:
        """Dimension of the continuous closed-loop state (plant 2 + integral 1 + lead n)."""
        return 3 + self.derivative.n_states
