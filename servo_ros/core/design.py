"""Loop design: the phase to add at crossover, the n-stage lead that adds it, and Kg.

Zhang et al. 2001 gives the lead (identical stages, centre frequency at the crossover); Wang 1979
gives the plant, the integral correction and the integral-first gain allocation.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from servo_ros.core.analysis import LoopAnalysis, analyze, open_loop_response
from servo_ros.core.lead import identical_stages
from servo_ros.core.params import (
    AmplifierParams,
    DerivativeKind,
    DerivativeParams,
    LoopParams,
)
from servo_ros.errors import DesignError, check_int_range, check_range

__all__ = ['DesignTargets', 'LoopDesign', 'design_loop']


@dataclass(frozen=True)
class DesignTargets:
    """What the loop design must achieve.

    Parameters
    ----------
    crossover : float
        Gain crossover frequency [rad/s]; also the lead centre frequency (Zhang et al. 2001,
        sec. 2).
    phase_margin_deg : float
        Phase margin at the crossover [deg].
    stages : int
        Number of identical lead stages (Zhang et al. 2001 Theorem 1; 5 by eq. (10)).
    """

    crossover: float
    phase_margin_deg: float
    stages: int = 5

    def __post_init__(self) -> None:
        check_range('crossover', self.crossover, 0.0, 1e5, lo_open=True)
        check_range('phase_margin_deg', self.phase_margin_deg, 0.0, 90.0, lo_open=True)
        check_int_range('stages', self.stages, 1, 12)


@dataclass(frozen=True)
class LoopDesign:
    """A designed loop and where its numbers come from.

    Attributes
    ----------
    params : LoopParams
        The designed loop (lead stages and ``kg`` filled in).
    targets : DesignTargets
        The targets.
    phi0_deg : float
        Phase the lead must add at the crossover [deg].
    plant_phase_deg, integral_phase_deg, sampling_phase_deg : float
        The phase budget at the crossover: plant (-180 deg), integral correction, and what the
        sampling adds (ZOH half sample and computation delay, exact for the sampled loop) [deg].
    lead_a, lead_t : float
        Stage ratio and time constant [s] of every stage.
    kg : float
        Amplifier gain that puts the crossover at the target [V/rad].
    analysis : LoopAnalysis
        Margins, bandwidths and poles of the designed sampled loop.
    """

    params: LoopParams
    targets: DesignTargets
    phi0_deg: float
    plant_phase_deg: float
    integral_phase_deg: float
    sampling_phase_deg: float
    lead_a: float
    lead_t: float
    kg: float
    analysis: LoopAnalysis

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dictionary."""
        out = {k: v for k, v in asdict(self).items() if k not in ('params', 'analysis')}
        out['analysis'] = self.analysis.to_dict()
        out['stages'] = self.targets.stages
        out['sample_period'] = self.params.sample_period
        out['discretization'] = self.params.discretization.value
        out['allocation'] = self.params.allocation.value
        return out


def _phase_deg(z: complex) -> float:
    return math.degrees(math.atan2(z.imag, z.real))


def design_loop(base: LoopParams, targets: DesignTargets) -> LoopDesign:
    """Design the lead and Kg of ``base`` for ``targets``.

    Parameters
    ----------
    base : LoopParams
        Plant, integral correction, sampling and allocation; its derivative block and
        ``kg`` are replaced.
    targets : DesignTargets
        Crossover, phase margin, number of stages.

    Returns
    -------
    LoopDesign

    Notes
    -----
    The phase budget uses the exact sampled loop at ``z = exp(j wc h)``: with a unit
    derivative block the loop phase is that of plant, integral stage and sampling, and
    ``phi0 = PM - 180 deg - arg L0`` is what the lead must add.  The stages are identical
    (Zhang et al. 2001 Theorem 1), centred at the crossover, and prewarped Tustin keeps their
    phase at ``wc`` exact.  ``Kg`` then puts ``|L(j wc)| = 1``.
    """
    wc = targets.crossover
    h = base.sample_period
    if wc * h >= math.pi:
        msg = (
            f'parameter {"crossover"!r} = {wc!r} is out of range: must be below the Nyquist '
            f'frequency pi/h = {math.pi / h:g} rad/s'
        )
        raise DesignError(msg)
    unit = replace(
        base,
        amplifier=replace(base.amplifier, kg=1.0),
        derivative=DerivativeParams(
            kind=DerivativeKind.LEAD, lead_a=1.0 + 1e-12, lead_t=1.0, lead_stages=1
        ),
        prewarp_frequency=wc,
    )
    w = np.array([wc])
    l0 = complex(open_loop_response(unit, w, sampled=True)[0])
    lct = complex(open_loop_response(unit, w, sampled=False)[0])
    loop_phase = _phase_deg(l0)
    ct_phase = _phase_deg(lct)
    integral_phase = ct_phase - (-180.0)
    integral_phase = (integral_phase + 180.0) % 360.0 - 180.0
    sampling_phase = ((loop_phase - ct_phase) + 180.0) % 360.0 - 180.0
    phi0 = targets.phase_margin_deg - 180.0 - loop_phase
    phi0 = (phi0 + 180.0) % 360.0 - 180.0
    if phi0 <= 0.0:
        msg = (
            f'the loop already has {targets.phase_margin_deg - phi0:.1f} deg phase margin at '
            f'crossover {wc:g} rad/s: no lead needed (phi0 = {phi0:.2f} deg); lower the crossover '
            'or raise the phase margin'
        )
        raise DesignError(msg)
    if phi0 / targets.stages >= 90.0:
        msg = (
            f'parameter {"stages"!r} = {targets.stages} is out of range: phi0 = {phi0:.1f} deg '
            'needs '
            f'more than {math.ceil(phi0 / 90.0)} stages (each adds < 90 deg)'
        )
        raise DesignError(msg)
    # the lead's sampled phase at wc equals phi0 exactly for prewarped Tustin; for ZOH stages it
    # does not, so phi0 is corrected until the sampled loop has the target margin
    phi_lead = phi0
    for _ in range(50):
        lead = identical_stages(math.radians(phi_lead), wc, targets.stages)
        st = lead.stages[0]
        shaped = replace(
            unit,
            derivative=DerivativeParams(
                kind=DerivativeKind.LEAD, lead_a=st.a, lead_t=st.T, lead_stages=targets.stages
            ),
        )
        lw = complex(open_loop_response(shaped, w, sampled=True)[0])
        err = targets.phase_margin_deg - (_phase_deg(lw) + 180.0)
        if abs(err) < 1e-10:
            break
        phi_lead += err
        if phi_lead / targets.stages >= 90.0:
            msg = (
                f'parameter {"stages"!r} = {targets.stages} is out of range: the sampled lead '
                f'needs {phi_lead:.1f} deg, more than {targets.stages} stages can add'
            )
            raise DesignError(msg)
    lmag = abs(lw)
    kg = 1.0 / lmag  # lmag was computed with kg = 1 (after allocation scaling)
    params = replace(shaped, amplifier=AmplifierParams(kg=kg, limit=base.amplifier.limit))
    return LoopDesign(
        params=params,
        targets=targets,
        phi0_deg=phi0,
        plant_phase_deg=-180.0,
        integral_phase_deg=integral_phase,
        sampling_phase_deg=sampling_phase,
        lead_a=st.a,
        lead_t=st.T,
        kg=kg,
        analysis=analyze(params),
    )
