"""Tolerance boxes: the robust: section, its validation, corners and chunked sampling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from servo_ros.core.config import load_scenario, node_values, read_sections
from servo_ros.core.uncertain import (
    CHUNK,
    Distribution,
    UncertainBox,
    UncertainParam,
    load_box,
    loop_at,
    sample_chunk,
    sample_sets,
)
from servo_ros.errors import ConfigError

DEFAULT_BOX = {
    'km_over_j': 0.2,
    'drive_limit': 0.1,
    'kg': 0.05,
    'integral_gain': 0.05,
    'tau_zero': 0.05,
    'tau_pole': 0.05,
}


def _robust_file(tmp_path: Path, params: dict[str, object]) -> Path:
    f = tmp_path / 'tol.yaml'
    f.write_text(yaml.safe_dump({'robust': {'ros__parameters': params}}))
    return f


def test_shipped_box_is_the_issue_default() -> None:
    scn = load_scenario('large_step')
    box = load_box(scn)
    assert box.names == tuple(DEFAULT_BOX)
    ctl = scn.values['controller']
    for p in box.params:
        nom = float(ctl[p.name])  # type: ignore[arg-type]
        assert p.nominal == nom
        assert p.distribution is Distribution.UNIFORM
        assert p.lo == pytest.approx(nom * (1 - DEFAULT_BOX[p.name]), rel=1e-15)
        assert p.hi == pytest.approx(nom * (1 + DEFAULT_BOX[p.name]), rel=1e-15)


def test_nodes_ignore_the_robust_section() -> None:
    scn = load_scenario('large_step')
    sections = read_sections(scn.files)
    assert any(s.pattern == '/robust' for s in sections)
    for kind in ('plant', 'controller', 'monitor'):
        assert node_values(sections, kind) == dict(scn.values[kind])


def test_range_normal_and_a_user_file(tmp_path: Path) -> None:
    f = _robust_file(
        tmp_path,
        {
            'kg': {'range': [350.0, 370.0], 'distribution': 'normal', 'sigma': 5.0},
            'initial_theta': {'nominal': 0.01, 'tolerance': 0.5},
        },
    )
    box = load_box(load_scenario('large_step', extra_files=[f]))
    kg = box.params[box.names.index('kg')]
    assert (kg.lo, kg.hi, kg.sigma) == (350.0, 370.0, 5.0)
    x = sample_sets(box, 500, 3)
    col = x[:, box.names.index('kg')]
    assert np.all((col >= 350.0) & (col <= 370.0))
    # truncated normal about the configured kg (362.7): the mean is pulled toward it
    assert abs(float(np.mean(col)) - 362.0) < 1.5
    th = x[:, box.names.index('initial_theta')]
    assert np.all((th >= 0.005) & (th <= 0.015))


@pytest.mark.parametrize(
    ('entry', 'text'),
    [
        ({'kg': {'tolerance': 1.5}}, "'kg'"),  # takes kg below 0
        ({'kg': {'tolerance': 0.0}}, 'zero-width'),
        ({'kg': {'range': [3.0, 3.0]}}, 'zero-width'),
        ({'kg': {'tolerance': 0.1, 'distribution': 'normal'}}, 'needs sigma'),
        ({'kg': {'tolerance': 0.1, 'distribution': 'cauchy'}}, 'cauchy'),
        ({'kg': {'tolerance': 0.1, 'sigma': 1.0}}, 'normal only'),
        ({'kg': {'tolerance': 0.1, 'range': [1.0, 2.0]}}, 'either'),
        ({'kg': {'tol': 0.1}}, "'tol'"),
        ({'kg': 0.1}, 'robust.kg'),
        ({'lead_stages': {'tolerance': 0.1}}, 'cannot carry'),
        ({'tau_zero': {'range': [0.2, 30.0]}}, 'tau_pole'),  # a corner with tau_zero > tau_pole
        ({'drive_limit': {'range': [-1.0, 6.0]}}, 'allowed [1e-06, 1000]'),
    ],
)
def test_bad_tolerances_are_one_line_errors(
    tmp_path: Path, entry: dict[str, object], text: str
) -> None:
    f = _robust_file(tmp_path, entry)
    with pytest.raises(ConfigError) as exc:
        load_box(load_scenario('large_step', extra_files=[f]))
    msg = str(exc.value)
    assert text in msg
    assert '\n' not in msg


def test_range_error_names_parameter_value_and_range() -> None:
    with pytest.raises(ConfigError, match=r"'kg'.*-181.*allowed \[1e-06, 1e\+09\]"):
        UncertainParam('kg', 362.7, 362.7 * (1 - 1.5), 362.7 * 2.5)


def test_chunked_sampling_does_not_depend_on_layout() -> None:
    box = load_box(load_scenario('large_step'))
    whole = sample_sets(box, 3 * CHUNK + 17, 11)
    parts = np.concatenate(
        [
            sample_sets(box, 100, 11, 0),
            sample_sets(box, 2 * CHUNK, 11, 100),
            sample_sets(box, CHUNK + 17 - 100, 11, 100 + 2 * CHUNK),
        ]
    )
    assert np.array_equal(whole, parts)
    assert np.array_equal(whole[CHUNK : 2 * CHUNK], sample_chunk(box, 11, 1))
    assert not np.array_equal(sample_chunk(box, 11, 0), sample_chunk(box, 12, 0))
    lo, hi = box.bounds()
    assert np.all((whole >= lo) & (whole <= hi))


def test_corners_and_growth() -> None:
    box = UncertainBox(
        (UncertainParam('kg', 2.0, 1.0, 4.0), UncertainParam('km_over_j', 1.0, 0.5, 1.5))
    )
    c = box.corners()
    assert c.shape == (4, 2)
    assert c[0].tolist() == [1.0, 0.5] and c[-1].tolist() == [4.0, 1.5]
    lo, hi = box.bounds(2.0)
    assert lo.tolist() == [0.0, 0.0] and hi.tolist() == [6.0, 2.0]


def test_loop_at_sets_the_values() -> None:
    scn = load_scenario('large_step')
    box = load_box(scn)
    x = box.corners()[-1]
    loop = loop_at(scn, box, x)
    assert loop.plant.km_over_j == x[0] and loop.amplifier.kg == x[2]
    assert loop.integral.tau_pole == x[5]
    assert loop_at(scn, box, box.nominal) == scn.loop
