"""Simulated region of attraction beside c* (servo_ros.core.roa)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from servo_ros.core.certify import PMethod, loop_lyapunov, loop_region
from servo_ros.core.config import load_scenario
from servo_ros.core.loop import X2_SCALE
from servo_ros.core.region import SearchOptions
from servo_ros.core.roa import certified_extent, roa_map, roa_maps, roa_search


@pytest.fixture(scope='module')
def levels() -> Any:
    loop = load_scenario('default').loop
    out = []
    for m in PMethod:
        lyap = loop_lyapunov(loop, m)
        c = loop_region(loop, lyap, options=SearchOptions(n_directions=1024, n_verify=0)).c_star
        out.append((lyap, c))
    return loop, out


def _x(loop: Any, theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    X = np.zeros((theta.size, loop.n_states))
    X[:, 0] = loop.effective_kg * theta
    X[:, 1] = X2_SCALE * omega
    return X


def test_certified_extent_is_the_widest_point_of_the_ellipse(levels: Any) -> None:
    loop, lv = levels
    rng = np.random.default_rng(3)
    for lyap, c in lv:
        th_c, om_c = certified_extent(loop, lyap, c)
        # random directions scaled onto the ellipse V = c: none reaches beyond the extents
        phi = rng.uniform(0, 2 * math.pi, 20000)
        d_th, d_om = th_c * np.cos(phi), om_c * np.sin(phi)
        v = lyap.V(_x(loop, d_th, d_om))
        k = np.sqrt(c / v)
        assert np.max(np.abs(k * d_th)) <= th_c * (1 + 1e-12)
        assert np.max(np.abs(k * d_om)) <= om_c * (1 + 1e-12)
        # and the extents are reached (to the sampling of the angle: 1 - cos(pi/20000) ~ 1e-8)
        assert np.max(np.abs(k * d_th)) >= th_c * (1 - 1e-6)


def test_one_simulation_serves_every_level(levels: Any) -> None:
    loop, lv = levels
    kw: dict[str, Any] = {'theta_max': 0.002, 'omega_max': 0.05, 'n': 5, 'duration': 1.0}
    both = roa_maps(loop, lv, **kw)
    for (lyap, c), m in zip(lv, both, strict=True):
        one = roa_map(loop, lyap, c, **kw)
        assert np.array_equal(one.converged, m.converged) and np.array_equal(one.V0, m.V0)
        assert (one.n_inside, one.min_V0_diverged) == (m.n_inside, m.min_V0_diverged)


def test_search_crosses_c_star_then_finds_a_start_that_does_not_converge(
    levels: Any,
) -> None:
    loop, lv = levels
    seen: list[str] = []
    s = roa_search(loop, lv, n=9, duration=5.0, progress=seen.append)
    assert s.found and len(seen) == len(s.scales) >= 2
    assert s.scales == [2.0 * 4.0**k for k in range(len(s.scales))]
    for m in s.first:  # the first grid: starts inside and outside c*, every inside one converges
        assert 1 < m.n_inside < m.V0.size and m.n_inside_converged == m.n_inside
    for m in s.last:  # the last: some start does not converge, above c* (the theorem)
        assert not np.all(m.converged) and m.min_V0_diverged > m.c_star
        assert m.conservatism == pytest.approx(m.min_V0_diverged / m.c_star)
    assert all(f == 1.0 for f in s.fractions[:-1]) and s.fractions[-1] < 1.0


def test_search_stops_at_the_widest_grid(levels: Any) -> None:
    loop, lv = levels
    th_c = max(certified_extent(loop, ly, c)[0] for ly, c in lv)
    s = roa_search(loop, lv, n=5, duration=2.0, max_theta=5 * th_c)
    assert not s.found and s.scales == pytest.approx([2.0, 5.0])
