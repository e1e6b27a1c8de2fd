"""Tests of the reference profiles (servo_ros.core.reference)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from servo_ros.core.reference import Profile, ProfileKind, load_csv_profile
from servo_ros.errors import ConfigError

EPS = float(np.finfo(np.float64).eps)


def _fd_check(prof: Profile, t: float, d3: float, d4: float, scale: float) -> None:
    """Central differences of theta and rate against rate and acc.

    Error of (f(t+e) - f(t-e))/(2e): e^2/6 |f'''| (truncation) + eps |f|/e (rounding); the
    bounds d3 >= |theta'''| and d4 >= |theta''''| are passed in, scale >= |theta|, |rate|.
    """
    e = 1e-5
    th_p, om_p, _ = prof.sample(t + e)
    th_m, om_m, _ = prof.sample(t - e)
    _, om, acc = prof.sample(t)
    tol_rate = e * e / 6.0 * d3 + 4 * EPS * scale / e
    tol_acc = e * e / 6.0 * d4 + 4 * EPS * scale / e
    assert abs((th_p - th_m) / (2 * e) - om) <= tol_rate
    assert abs((om_p - om_m) / (2 * e) - acc) <= tol_acc


def test_hold() -> None:
    p = Profile(kind=ProfileKind.HOLD, offset=0.3, amplitude=5.0)
    for t in (0.0, 1.0, 1e6):
        assert p.sample(t) == (0.3, 0.0, 0.0)
    assert Profile().sample(2.0) == (0.0, 0.0, 0.0)


def test_step() -> None:
    p = Profile(kind=ProfileKind.STEP, offset=0.1, amplitude=0.01, start=0.5)
    assert p.sample(0.4999) == (0.1, 0.0, 0.0)
    assert p.sample(0.5) == (0.1 + 0.01, 0.0, 0.0)
    assert p.sample(7.0) == (0.1 + 0.01, 0.0, 0.0)


def test_ramp() -> None:
    p = Profile(kind=ProfileKind.RAMP, offset=-0.2, rate=0.05, start=1.0)
    assert p.sample(0.5) == (-0.2, 0.0, 0.0)
    th, om, acc = p.sample(3.0)
    assert th == pytest.approx(-0.2 + 0.05 * 2.0, rel=1e-15)
    assert (om, acc) == (0.05, 0.0)


def test_sine_values_and_derivatives() -> None:
    a, f = 1.7453292519943296e-3, 0.5  # 0.1 deg at 0.5 Hz (sine_tracking scenario)
    p = Profile(kind=ProfileKind.SINE, offset=0.01, amplitude=a, frequency=f, start=0.2)
    w = 2 * math.pi * f
    assert p.sample(0.1) == (0.01, 0.0, 0.0)
    th, om, acc = p.sample(0.2 + 0.3)
    assert th == pytest.approx(0.01 + a * math.sin(w * 0.3), rel=1e-15)
    assert om == pytest.approx(a * w * math.cos(w * 0.3), rel=1e-15)
    assert acc == pytest.approx(-a * w * w * math.sin(w * 0.3), rel=1e-15)
    for t in np.linspace(0.25, 5.0, 37):
        _fd_check(p, float(t), a * w**3, a * w**4, 0.01 + a * w)


def test_sum_of_sines_values_and_derivatives() -> None:
    comps = ((1e-3, 0.5, 0.0), (2e-4, 3.0, 1.0), (5e-5, 11.0, -0.4))
    p = Profile(kind=ProfileKind.SINES, offset=-0.05, sines=comps, start=0.1)
    assert p.sample(0.05) == (-0.05, 0.0, 0.0)
    tau = 0.7
    th, om, acc = p.sample(0.1 + tau)
    ws = [2 * math.pi * fr for _, fr, _ in comps]
    want_th = -0.05 + sum(
        am * math.sin(w * tau + ph) for (am, _, ph), w in zip(comps, ws, strict=True)
    )
    want_om = sum(
        am * w * math.cos(w * tau + ph) for (am, _, ph), w in zip(comps, ws, strict=True)
    )
    assert th == pytest.approx(want_th, rel=1e-14)
    assert om == pytest.approx(want_om, rel=1e-13)
    d3 = sum(am * w**3 for (am, _, _), w in zip(comps, ws, strict=True))
    d4 = sum(am * w**4 for (am, _, _), w in zip(comps, ws, strict=True))
    sc = 0.05 + sum(am * w for (am, _, _), w in zip(comps, ws, strict=True))
    for t in np.linspace(0.2, 3.0, 29):
        _fd_check(p, float(t), d3, d4, sc)
    assert isinstance(acc, float)


def test_table_interpolates_and_clamps() -> None:
    p = Profile(
        kind=ProfileKind.TABLE, offset=1.0, table_t=(0.0, 1.0, 3.0), table_theta=(0.0, 0.1, -0.1)
    )
    assert p.sample(-1.0) == (1.0, 0.0, 0.0)
    th, om, acc = p.sample(0.5)
    assert th == pytest.approx(1.05, rel=1e-15)
    assert om == pytest.approx(0.1, rel=1e-15)
    assert acc == 0.0
    th, om, _ = p.sample(2.0)
    assert th == pytest.approx(1.0, abs=1e-15)
    assert om == pytest.approx(-0.1, rel=1e-15)
    th, om, acc = p.sample(5.0)
    assert (th, om, acc) == (pytest.approx(0.9, rel=1e-15), 0.0, 0.0)  # type: ignore[comparison-overlap]
    # at a breakpoint the left and right limits agree (continuous interpolation)
    assert p.sample(1.0)[0] == pytest.approx(1.1, rel=1e-15)


@pytest.mark.parametrize(
    ('kw', 'name'),
    [
        ({'kind': 'sine'}, 'profile'),
        ({'frequency': 0.0}, 'frequency'),
        ({'frequency': 2e3}, 'frequency'),
        ({'start': -1.0}, 'start'),
        ({'offset': math.nan}, 'offset'),
        ({'amplitude': math.inf}, 'amplitude'),
        ({'rate': math.nan}, 'rate'),
        ({'kind': ProfileKind.SINES}, 'sines'),
        ({'kind': ProfileKind.SINES, 'sines': ((1.0, 0.0, 0.0),)}, 'sines[0].frequency'),
        ({'kind': ProfileKind.SINES, 'sines': ((math.nan, 1.0, 0.0),)}, 'sines[0].amplitude'),
        ({'kind': ProfileKind.TABLE, 'table_t': (0.0,), 'table_theta': (0.0,)}, 'csv_path'),
        ({'kind': ProfileKind.TABLE, 'table_t': (0.0, 1.0), 'table_theta': (0.0,)}, 'csv_path'),
        (
            {'kind': ProfileKind.TABLE, 'table_t': (0.0, 1.0, 1.0), 'table_theta': (0, 0, 0)},
            'csv_path',
        ),
    ],
)
def test_invalid_profiles(kw: dict[str, object], name: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(f"'{name}'")):
        Profile(**kw)  # type: ignore[arg-type]


def _csv(tmp_path: Path, text: str) -> Path:
    p = tmp_path / 'ref.csv'
    p.write_text(text)
    return p


def test_csv_loader(tmp_path: Path) -> None:
    p = _csv(tmp_path, 't,theta\n# a comment\n0.0,0.0\n0.5,0.002\n\n1.0,0.001\n')
    prof = load_csv_profile(p, offset=0.1)
    assert prof.kind is ProfileKind.TABLE
    assert prof.table_t == (0.0, 0.5, 1.0)
    assert prof.table_theta == (0.0, 0.002, 0.001)
    assert prof.sample(0.25)[0] == pytest.approx(0.101, rel=1e-15)
    # no header is fine too
    assert load_csv_profile(_csv(tmp_path, '0,1\n2,3\n')).table_t == (0.0, 2.0)


def test_csv_loader_errors(tmp_path: Path) -> None:
    missing = tmp_path / 'missing.csv'
    with pytest.raises(ConfigError, match='no such file') as info:
        load_csv_profile(missing)
    assert str(missing) in str(info.value)
    with pytest.raises(ConfigError, match='line 3 is not "t, theta"'):
        load_csv_profile(_csv(tmp_path, 't,theta\n0,0\nabc,0.1\n'))
    with pytest.raises(ConfigError, match='line 2 is not "t, theta"'):
        load_csv_profile(_csv(tmp_path, '0,0\n1\n'))
    with pytest.raises(ConfigError, match='time must increase strictly'):
        load_csv_profile(_csv(tmp_path, '0,0\n1,0\n1,0.1\n2,0\n'))
    with pytest.raises(ConfigError):
        load_csv_profile(_csv(tmp_path, '0,0\n2,0\n1,0.1\n'))
    with pytest.raises(ConfigError, match='finite'):
        load_csv_profile(_csv(tmp_path, '0,0\n1,nan\n'))
    with pytest.raises(ConfigError):
        load_csv_profile(_csv(tmp_path, '0,0\n'))  # a single row is no table
    with pytest.raises(ConfigError, match='>= 2 rows'):
        load_csv_profile(_csv(tmp_path, 't,theta\n'))
