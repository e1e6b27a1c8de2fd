"""Argument helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from servo_ros.core.config import Scenario, load_scenario
from servo_ros.core.schema import spec

__all__ = [
    'FOXGLOVE_PORT',
    'OneLineParser',
    'add_config_args',
    'add_foxglove_arg',
    'existing_dir',
    'float_in',
    'int_in',
    'new_file',
    'param_file',
    'param_value',
    'scenario_from_args',
    'topic_list',
]

FOXGLOVE_PORT = 8765
"""Foxglove's default WebSocket port (``ws://localhost:8765``)."""


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def _bad(text: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(text)


def _number(text: str, kind: type) -> float:
    try:
        v = kind(text)
    except ValueError:
        raise _bad(f'{text!r} is not {"an integer" if kind is int else "a number"}') from None
    if kind is float and not math.isfinite(v):
        raise _bad(f'{text!r} must be a finite number')
    return float(v)


def _range_text(lo: float | None, hi: float | None, lo_open: bool) -> str:
    if hi is None:
        return f'must be {">" if lo_open else ">="} {lo:g}'
    return f'allowed {"(" if lo_open else "["}{lo:g}, {hi:g}]'


def float_in(
    lo: float | None = None, hi: float | None = None, *, lo_open: bool = False
) -> Callable[[str], float]:
    """An argparse ``type``: a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""

    def conv(text: str) -> float:
        v = _number(text, float)
        low = lo is not None and (v <= lo if lo_open else v < lo)
        if low or (hi is not None and v > hi):
            raise _bad(f'{v:g} is out of range: {_range_text(lo, hi, lo_open)}')
        return v

    return conv


def int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[lo, hi]``."""

    def conv(text: str) -> int:
        v = int(_number(text, int))
        if v < lo or (hi is not None and v > hi):
            raise _bad(f'{v} is out of range: {_range_text(lo, hi, False)}')
        return v

    return conv


def param_value(name: str) -> Callable[[str], float]:
    """An argparse ``type`` for an option that sets parameter ``name``: the range of the
    parameter table (:mod:`servo_ros.core.schema`), so the CLI and the docs agree."""
    p = spec(name)
    conv = (
        int_in(-(2**63) if p.lo is None else int(p.lo), None if p.hi is None else int(p.hi))
        if isinstance(p.default, int) and not isinstance(p.default, bool)
        else float_in(p.lo, p.hi)
    )
    return conv


def param_file(text: str) -> str:
    """An argparse ``type``: a readable parameter file."""
    path = Path(text)
    if path.is_dir():
        raise _bad(f'{text} is a directory, not a parameter file')
    if not path.exists():
        raise _bad(f'{text} does not exist')
    try:
        with path.open('rb'):
            pass
    except OSError as exc:
        raise _bad(f'{text} cannot be read ({exc.strerror})') from None
    return text


def existing_dir(text: str) -> Path:
    """An argparse ``type``: a path whose parent directory exists (a directory to create or
    reuse); not an existing file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise _bad(f'{text} exists and is not a directory')
    parent = path.resolve().parent
    if not parent.is_dir():
        raise _bad(f'the parent directory {parent} does not exist')
    return path


def new_file(text: str) -> Path:
    """An argparse ``type``: a file to write: not a directory, in an existing directory."""
    path = Path(text)
    if path.is_dir():
        raise _bad(f'{text} is a directory, not a file')
    parent = path.resolve().parent
    if not parent.is_dir():
        raise _bad(f'the parent directory {parent} does not exist')
    return path


def topic_list(text: str) -> tuple[str, ...]:
    """An argparse ``type``: a comma list of topic names (at least one)."""
    topics = tuple(t.strip() for t in text.split(',') if t.strip())
    if not topics:
        raise _bad(f'{text!r} names no topic')
    return topics


def add_foxglove_arg(p: argparse.ArgumentParser, *, serves: str) -> None:
    """``--foxglove [PORT]`` (default :data:`FOXGLOVE_PORT`; 0: any free port)."""
    p.add_argument(
        '--foxglove',
        type=int_in(0, 65535),
        nargs='?',
        const=FOXGLOVE_PORT,
        metavar='PORT',
        help=f'{serves} on ws://127.0.0.1:PORT (default {FOXGLOVE_PORT}; 0: any free port)',
    )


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
        type=param_file,
        metavar='FILE',
        help='extra ROS parameter file applied after the scenario (repeatable)',
    )
    p.add_argument('--json', action='store_true', help='print JSON on stdout')


def scenario_from_args(args: argparse.Namespace, *, duration: float | None = None) -> Scenario:
    """Load the scenario named on the command line."""
    return load_scenario(args.scenario, extra_files=args.params_file, duration=duration)
