"""Argument helpers shared by the subcommands."""

from __future__ import annotations

import argparse
from dataclasses import replace

from servo_ros.core.config import Scenario, load_scenario
from servo_ros.core.design import DesignTargets, LoopDesign, design_loop
from servo_ros.core.schema import Value

__all__ = ['add_config_args', 'design_from_config', 'scenario_from_args']


def add_config_args(p: argparse.ArgumentParser, *, default_scenario: str = 'default') -> None:
    """``--scenario`` and ``--params-file`` (repeatable)."""
    p.add_argument(
        '--scenario',
        default=default_scenario,
        metavar='NAME',
        help=f'scenario in config/scenarios (default: {default_scenario})',
    )
    p.add_argument(
        '--params-file',
        action='append',
        default=[],
        metavar='FILE',
        help='extra ROS parameter file applied after the scenario (repeatable)',
    )
    p.add_argument('--json', action='store_true', help='print JSON on stdout')


def scenario_from_args(args: argparse.Namespace, *, duration: float | None = None) -> Scenario:
    """Load the scenario named on the command line."""
    return load_scenario(args.scenario, extra_files=args.params_file, duration=duration)


def _f(values: dict[str, Value] | object, name: str) -> float:
    assert isinstance(values, dict)
    v = values[name]
    assert isinstance(v, int | float)
    return float(v)


def design_from_config(scn: Scenario) -> LoopDesign:
    """Re-run the design for the targets written in the configuration."""
    values = dict(scn.values['controller'])
    wc = _f(values, 'design_crossover')
    targets = DesignTargets(
        crossover=wc,
        phase_margin_deg=_f(values, 'design_phase_margin'),
        stages=scn.loop.derivative.lead_stages,
    )
    return design_loop(replace(scn.loop, prewarp_frequency=wc), targets)
