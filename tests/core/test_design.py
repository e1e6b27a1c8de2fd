"""Tests of the loop design (servo_ros.core.design)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from servo_ros.core.analysis import open_loop_response
from servo_ros.core.config import config_dir, load_scenario
from servo_ros.core.design import DesignTargets, LoopDesign, design_loop
from servo_ros.core.params import Allocation, DerivativeKind, Discretization, LoopParams
from servo_ros.errors import ConfigError, DesignError

# analyze() reads the phase margin by linear interpolation on its grid (error ~1e-6 deg, see
# test_analysis); the exact check evaluates L at the crossover directly
PM_TOL_DEG = 1e-5
TARGETS = DesignTargets(crossover=35.0, phase_margin_deg=65.0, stages=5)


def _l(params: LoopParams, w: float) -> complex:
    return complex(open_loop_response(params, np.array([w]))[0])


@pytest.fixture(scope='module')
def design(default_loop: LoopParams) -> LoopDesign:
    return design_loop(default_loop, TARGETS)


def _check_meets_targets(d: LoopDesign, targets: DesignTargets) -> None:
    lc = _l(d.params, targets.crossover)
    # |L(j wc)| = 1 and arg L = PM - 180 deg, exactly (one evaluation of the same formula)
    assert abs(lc) == pytest.approx(1.0, abs=1e-12)
    assert 180.0 + math.degrees(np.angle(lc)) == pytest.approx(targets.phase_margin_deg, abs=1e-9)
    # and the analysis of the designed sampled loop reports them
    assert d.analysis.sampled
    assert d.analysis.crossover == pytest.approx(targets.crossover, rel=1e-9)
    assert d.analysis.phase_margin_deg == pytest.approx(targets.phase_margin_deg, abs=PM_TOL_DEG)


def test_designed_loop_has_the_target_crossover_and_phase_margin(design: LoopDesign) -> None:
    _check_meets_targets(design, TARGETS)
    assert design.analysis.spectral_radius < 1.0


@pytest.mark.parametrize(
    'variant',
    [
        'delay',
        'conventional',
        'h4ms',
        'crossover60_pm45_n4',
        'zoh',
    ],
)
def test_design_meets_targets_for_other_loops(default_loop: LoopParams, variant: str) -> None:
    base, targets = default_loop, TARGETS
    if variant == 'delay':
        base = replace(base, computation_delay=True)
    elif variant == 'conventional':
        base = replace(base, allocation=Allocation.CONVENTIONAL)
    elif variant == 'h4ms':
        base = replace(base, sample_period=4e-3)
    elif variant == 'zoh':
        base = replace(base, discretization=Discretization.ZOH)
    else:
        targets = DesignTargets(crossover=60.0, phase_margin_deg=45.0, stages=4)
    _check_meets_targets(design_loop(base, targets), targets)


def test_stages_are_identical_with_theorem1_ratio(design: LoopDesign) -> None:
    n = TARGETS.stages
    phi = math.radians(design.phi0_deg) / n
    # Zhang et al. 2001 Theorem 1: a = (1 + sin(phi0/n))/(1 - sin(phi0/n));
    # centre 1/(T sqrt(a)) = wc
    a = (1.0 + math.sin(phi)) / (1.0 - math.sin(phi))
    assert design.lead_a == pytest.approx(a, rel=1e-12)
    assert design.lead_t == pytest.approx(1.0 / (TARGETS.crossover * math.sqrt(a)), rel=1e-12)
    d = design.params.derivative
    assert d.kind is DerivativeKind.LEAD
    assert (d.lead_a, d.lead_t, d.lead_stages) == (design.lead_a, design.lead_t, n)
    assert design.params.prewarp_frequency == TARGETS.crossover
    assert design.params.amplifier.kg == design.kg
    # each stage gives its largest lead arcsin((a-1)/(a+1)) = phi0/n at the crossover
    assert math.asin((a - 1.0) / (a + 1.0)) == pytest.approx(phi, rel=1e-12)


def test_phase_budget_adds_up(design: LoopDesign) -> None:
    wc, h = TARGETS.crossover, design.params.sample_period
    # plant + integral correction + sampling + lead = PM - 180 deg at the crossover
    total = design.plant_phase_deg + design.integral_phase_deg + design.sampling_phase_deg
    assert total + design.phi0_deg == pytest.approx(TARGETS.phase_margin_deg - 180.0, abs=1e-9)
    g = 200.0 * (0.22j * wc + 1.0) / (22j * wc + 1.0)
    assert design.integral_phase_deg == pytest.approx(math.degrees(np.angle(g)), abs=1e-6)
    # the holds lag by between w h/2 and w h (see test_analysis): about -1 deg at 35 rad/s
    assert -math.degrees(wc * h) <= design.sampling_phase_deg <= -0.45 * math.degrees(wc * h)


def test_config_is_the_output_of_design(default_loop: LoopParams) -> None:
    scen = load_scenario('default')
    ctl = scen.values['controller']
    targets = DesignTargets(
        crossover=float(ctl['design_crossover']),  # type: ignore[arg-type]
        phase_margin_deg=float(ctl['design_phase_margin']),  # type: ignore[arg-type]
        stages=int(ctl['lead_stages']),  # type: ignore[arg-type]
    )
    d = design_loop(scen.loop, targets)
    # the YAML holds repr() of the designed floats: equal to the last digit (rel 1e-12)
    assert scen.loop.amplifier.kg == pytest.approx(d.kg, rel=1e-12)
    assert scen.loop.derivative.lead_a == pytest.approx(d.lead_a, rel=1e-12)
    assert scen.loop.derivative.lead_t == pytest.approx(d.lead_t, rel=1e-12)
    assert scen.loop.prewarp_frequency == targets.crossover
    assert scen.loop == default_loop
    # provenance: the file says which command produced the numbers
    text = (config_dir() / 'servo_loop.yaml').read_text()
    assert 'servo-ros design' in text


def test_infeasible_phase_per_stage_is_a_design_error(default_loop: LoopParams) -> None:
    # PM 89 deg at 35 rad/s needs phi0 ~ 97 deg: one stage cannot lead >= 90 deg
    with pytest.raises(DesignError, match="'stages'") as info:
        design_loop(default_loop, DesignTargets(crossover=35.0, phase_margin_deg=89.0, stages=1))
    assert isinstance(info.value, ValueError)
    # two stages can
    ok = design_loop(default_loop, DesignTargets(crossover=35.0, phase_margin_deg=89.0, stages=2))
    assert ok.phi0_deg > 90.0


def test_crossover_above_nyquist_is_a_design_error(default_loop: LoopParams) -> None:
    # pi/h = 3141.6 rad/s for h = 1 ms
    with pytest.raises(DesignError, match=r"'crossover'.*3141\.59"):
        design_loop(default_loop, DesignTargets(crossover=4000.0, phase_margin_deg=45.0))
    with pytest.raises(DesignError, match="'crossover'"):
        design_loop(default_loop, DesignTargets(crossover=math.pi / 1e-3, phase_margin_deg=45.0))


@pytest.mark.parametrize(
    ('kw', 'name'),
    [
        ({'crossover': 0.0, 'phase_margin_deg': 45.0}, 'crossover'),
        ({'crossover': math.nan, 'phase_margin_deg': 45.0}, 'crossover'),
        ({'crossover': 35.0, 'phase_margin_deg': 0.0}, 'phase_margin_deg'),
        ({'crossover': 35.0, 'phase_margin_deg': 95.0}, 'phase_margin_deg'),
        ({'crossover': 35.0, 'phase_margin_deg': 45.0, 'stages': 0}, 'stages'),
        ({'crossover': 35.0, 'phase_margin_deg': 45.0, 'stages': 13}, 'stages'),
    ],
)
def test_invalid_targets_are_config_errors(kw: dict[str, float], name: str) -> None:
    with pytest.raises(ConfigError, match=f"'{name}'"):
        DesignTargets(**kw)  # type: ignore[arg-type]


def test_to_dict_is_json(design: LoopDesign) -> None:
    d = design.to_dict()
    text = json.dumps(d)
    assert json.loads(text)['kg'] == design.kg
    assert d['stages'] == 5
    assert d['discretization'] == 'tustin'
    assert d['allocation'] == 'integral_first'
