"""Controller-side input rules without ROS: validation of table states and references."""

from __future__ import annotations

import math

import numpy as np

from servo_ros.core.schema import spec
from servo_ros.nodes.controller import MAX_ANGLE, MAX_RATE, input_fault

ARCSEC = math.pi / (180 * 3600)  # [rad]


def test_a_plausible_sample_passes() -> None:
    assert input_fault(('table',), (0.01,), (-0.2,), (6.0,)) == ''
    assert input_fault(['table'], [0.0], [0.0], [0.0]) == ''  # any sequence type
    # the bounds themselves are sane
    assert input_fault(('table',), (-MAX_ANGLE,), (MAX_RATE,), (0.0,)) == ''


def test_shape_is_checked_first() -> None:
    assert input_fault((), (), (), ()) == 'malformed'  # an empty JointState
    assert input_fault(('table',), (), (0.0,), (0.0,)) == 'malformed'
    assert input_fault(('table',), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)) == 'malformed'
    assert input_fault(('table',), (0.0,), (0.0,), ()) == 'malformed'  # effort too
    assert input_fault(('garbage',), (0.0,), (0.0,), (0.0,)) == 'malformed'
    assert input_fault(('table', 'table'), (0.0,), (0.0,), (0.0,)) == 'malformed'
    assert input_fault(('table',), (math.nan, 0.0), (0.0,), (0.0,)) == 'malformed'


def test_every_value_must_be_finite() -> None:
    for bad in (math.nan, math.inf, -math.inf):
        assert input_fault(('table',), (bad,), (0.0,), (0.0,)) == 'non_finite'
        assert input_fault(('table',), (0.0,), (bad,), (0.0,)) == 'non_finite'
        assert input_fault(('table',), (0.0,), (0.0,), (bad,)) == 'non_finite'
    # NaN compares false with any bound: it must not slip through the range test
    assert input_fault(('table',), (math.nan,), (1e300,), (0.0,)) == 'non_finite'


def test_range_bounds() -> None:
    above_angle = math.nextafter(MAX_ANGLE, math.inf)
    above_rate = math.nextafter(MAX_RATE, math.inf)
    assert input_fault(('table',), (above_angle,), (0.0,), (0.0,)) == 'out_of_range'
    assert input_fault(('table',), (-above_angle,), (0.0,), (0.0,)) == 'out_of_range'
    assert input_fault(('table',), (0.0,), (above_rate,), (0.0,)) == 'out_of_range'
    assert input_fault(('table',), (0.0,), (-above_rate,), (0.0,)) == 'out_of_range'
    assert input_fault(('table',), (1e300,), (1e300,), (1e300,)) == 'out_of_range'
    # the effort (applied drive / reference acceleration) has no range rule, only finiteness
    assert input_fault(('table',), (0.0,), (0.0,), (1e300,)) == ''


def test_bounds_keep_the_resolution_and_every_valid_configuration() -> None:
    """The reasons given in the docstrings of MAX_ANGLE and MAX_RATE."""
    # float64 still resolves 1/40 arcsec at MAX_ANGLE (the servo is arc-second accurate)
    assert np.spacing(MAX_ANGLE) < ARCSEC / 40
    # the largest angle a valid run reaches: the fastest ramp over the longest run (+ offset)
    ramp, duration, offset = spec('rate').hi, spec('duration').hi, spec('offset').hi
    assert ramp is not None and duration is not None and offset is not None
    assert 9 * (ramp * duration + offset) <= MAX_ANGLE
    # the fastest valid reference rate: the largest sine amplitude at the highest frequency
    amp, freq = spec('amplitude').hi, spec('frequency').hi
    assert amp is not None and freq is not None
    assert amp * 2 * math.pi * freq < MAX_RATE
    # and the fastest valid switch-on rate
    w0 = spec('initial_omega').hi
    assert w0 is not None and w0 < MAX_RATE
