"""The soak runner (``python -m servo_ros.faults.soak``, ``make soak``): its verdicts on
made-up figures, and a 20 s smoke run of the real thing (the 10-minute soak is not a test).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_ros.faults import soak

pytestmark = [pytest.mark.faults]

H = 1e-3


def _samples(growth_kib: dict[str, float], seconds: float = 100.0) -> list[dict[str, Any]]:
    """RSS samples every second: 50 MiB at the start, growing linearly by ``growth_kib``."""
    out = []
    for i in range(int(seconds) + 1):
        t = float(i)
        rss = {n: int(50 * 1024 + g * t / seconds) for n, g in growth_kib.items()}
        out.append({'t': t, 'rss_kib': rss, 'steps': t / H, 'missed': 0.0})
    return out


@pytest.mark.fast_faults
def test_memory_bounds() -> None:
    # 100 s at 1 kHz, after the 10 s warm-up 90 s = 90000 steps
    steps = 90 / H
    plant_ok = soak.PLANT_BYTES_PER_STEP * steps / 1024 * 0.9 * 100 / 90  # 90 % of the bound
    mem = soak._memory(
        _samples({'plant': plant_ok, 'monitor': 10 * 1024, 'recorder': 20 * 1024}), 100.0, 1 / H
    )
    assert mem['plant']['ok'] and mem['monitor']['ok']
    assert not mem['recorder']['ok']  # 20 MiB over the run, 18 after the warm-up: > 16 MiB
    assert mem['monitor']['growth_mib'] == pytest.approx(9.0, rel=1e-3)  # 10 MiB x 90/100
    fat = soak._memory(_samples({'plant': 2 * plant_ok}), 100.0, 1 / H)
    assert not fat['plant']['ok']


@pytest.mark.fast_faults
def test_drift_verdicts() -> None:
    n = 20_000
    t = np.arange(n) * H + 1e-5 * np.sin(np.arange(n))  # on schedule, 10 us jitter
    fig = {
        'minutes': n * H / 60,
        'plant': {'steps': n, 'counters': {'missed_steps': 0}},
        'samples': _samples({'plant': 0.0}, 20.0),
        'step_s': t,
    }
    d = soak._drift(fig, H)
    assert d['ok'] and abs(d['period_rel_error']) < 1e-6
    slow = dict(fig, step_s=np.arange(n) * H * 1.002)  # one step lost every 500
    assert not soak._drift(slow, H)['ok']
    short = dict(fig, plant={'steps': n - 1, 'counters': {}})
    assert not soak._drift(short, H)['ok']
    # missed steps creeping up: 0 % in the first tenth, 5 % in the last
    samples = _samples({'plant': 0.0}, 20.0)
    for s in samples:
        s['missed'] = 0.0 if s['t'] < 18 else (s['t'] - 18) / H * 0.05
    assert not soak._drift(dict(fig, samples=samples), H)['ok']


@pytest.mark.ros
def test_soak_smoke_20s(tmp_path: Path) -> None:
    out = tmp_path / 'soak'
    p = subprocess.run(
        [
            *(sys.executable, '-m', 'servo_ros.faults.soak', '--minutes', str(20 / 60)),
            *('--sample-every', '1', '--out', str(out), '--json'),
        ],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert p.stdout, p.stderr[-2000:]
    v = json.loads(p.stdout)
    (tmp_path / 'verdict.json').write_text(p.stdout)
    assert set(v['memory']) == {'plant', 'controller', 'reference', 'monitor', 'recorder'}
    assert v['drift']['steps'] == v['drift']['steps_target'] == 20_000
    assert v['verdicts'] == {'memory': True, 'drift': True, 'bag': True}, json.dumps(v, indent=1)
    assert p.returncode == 0
