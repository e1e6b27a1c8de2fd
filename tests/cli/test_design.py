"""``servo-ros design``: s-plane and z-plane poles paired by the mapping z = exp(s h)."""

from __future__ import annotations

import cmath
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm

from servo_ros.cli.design_cmd import pair_poles
from servo_ros.cli.main import main
from servo_ros.core.analysis import analyze
from servo_ros.core.config import load_scenario
from servo_ros.core.loop import LoopModel
from servo_ros.core.params import Discretization

EPS = np.finfo(float).eps


def test_the_exact_zoh_image_pairs_to_rounding() -> None:
    """exp(A h) has the eigenvalues exp(s h) exactly: every pair meets the mapping to within
    the eigenvalue error of the two eigen-solvers, eps * ||M|| * cond(eigenvectors) for
    each matrix M (Bauer-Fike), however the sampled poles are ordered."""
    loop = load_scenario('default').loop
    h = loop.sample_period
    a = LoopModel(loop).linear_matrix()
    m = expm(a * h)
    s_poles, va = np.linalg.eig(a)
    z_poles, vm = np.linalg.eig(m)
    tol = (
        10
        * EPS
        * (
            np.linalg.norm(a, 2) * h * np.linalg.cond(va)
            + np.linalg.norm(m, 2) * np.linalg.cond(vm)
        )
    )
    shuffled = np.random.default_rng(1).permutation(z_poles)
    pairs = pair_poles(list(s_poles), list(shuffled[::-1]), h)
    assert len(pairs) == len(s_poles) and all(p.s is not None and p.z is not None for p in pairs)
    used = sorted((p.z.real, p.z.imag) for p in pairs if p.z is not None)
    assert used == sorted((z.real, z.imag) for z in z_poles)  # each sampled pole once
    for p in pairs:
        assert p.s is not None and p.z is not None
        assert abs(p.z - cmath.exp(p.s * h)) <= tol, (p, tol)
    assert [abs(p.s) for p in pairs] == sorted((abs(p.s) for p in pairs), reverse=True)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ('discretization', 'delay'),
    [(Discretization.TUSTIN, False), (Discretization.ZOH, False), (Discretization.TUSTIN, True)],
)
def test_the_sampled_loop_pairs_unambiguously(discretization: Discretization, delay: bool) -> None:
    """The designed sampled loop: no pair meets the mapping exactly (the held input is an
    equivalent h/2 delay, the lead is discretised), but the sampled loop is an O(h)
    perturbation of dynamics whose fastest rate is |s|max, so each pole moves by at most
    about h |s|max^2 in the s-plane (measured: at most 0.65 of that); and each z is closer to
    its own exp(s h) than half the distance to any other continuous pole's image, so the
    pairing is the only sensible one."""
    loop = replace(
        load_scenario('default').loop, discretization=discretization, computation_delay=delay
    )
    h = loop.sample_period
    an = analyze(loop)
    pairs = pair_poles(an.poles_continuous, an.poles_discrete, h)
    s_max = max(abs(s) for s in an.poles_continuous)
    images = [cmath.exp(s * h) for s in an.poles_continuous]
    paired = [p for p in pairs if p.s is not None and p.z is not None]
    assert len(paired) == len(an.poles_continuous)
    for p in paired:
        assert p.s is not None and p.z is not None and p.s_of_z is not None
        assert abs(p.s_of_z - p.s) <= h * s_max**2, p
        own = cmath.exp(p.s * h)
        others = [abs(own - e) for e in images if abs(e - own) > 1e-12]
        assert p.mismatch < 0.5 * min(others), p
    extra = [p for p in pairs if p.s is None]
    assert len(extra) == len(an.poles_discrete) - len(an.poles_continuous)
    if delay:  # the computation delay's state: a sampled pole near z = 0, listed last
        assert extra and pairs[-1] is extra[-1] and abs(extra[0].z) < 0.01  # type: ignore[arg-type]
        assert math.isnan(extra[0].mismatch)


def test_design_table_puts_each_s_beside_its_z(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['design']) == 0
    out = capsys.readouterr().out
    lines = out[out.index('Closed-loop poles') :].splitlines()[3:11]
    h = load_scenario('default').loop.sample_period
    for line in lines:
        cells = line.split()
        s, z = complex(cells[1]), complex(cells[3])
        # the table's 6 significant digits bound the error of exp(s h) read from it
        assert abs(z - cmath.exp(s * h)) < 3e-3, line
    # the case: the fastest pair, s = -50 +- 59j, is no longer beside z = 0.9958
    assert lines[0].split()[1].startswith('-50.3') and lines[0].split()[3].startswith('0.950')
    assert max(map(len, out.splitlines())) <= 100
