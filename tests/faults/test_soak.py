"""The soak runner (``python -m tools.faults.soak``, ``make soak``): its verdicts on
made-up figures, and a 20 s smoke run of the real thing (the 10-minute soak is not a test).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.faults.helpers import report, require
from tools.faults import soak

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
    # 100 s at 1 kHz: judged from the 10 s warm-up to the last-but-one sample (t = 98 s; the
    # sample at 100 s has all 100 000 steps), 88 % of the growth
    mem = soak._memory(
        _samples({'plant': 15 * 1024, 'monitor': 10 * 1024, 'recorder': 20 * 1024}), 100.0, 1 / H
    )
    assert mem['plant']['ok'] and mem['monitor']['ok']
    assert not mem['recorder']['ok']  # 20 MiB over the run, 17.6 judged: > 16 MiB
    assert mem['monitor']['growth_mib'] == pytest.approx(8.8, rel=1e-3)  # 10 MiB x 88/100
    assert mem['plant']['bound'] == mem['recorder']['bound'] == '<= 16 MiB'  # one bound


@pytest.mark.fast_faults
def test_memory_bound_catches_a_float_per_step_in_a_10_minute_soak() -> None:
    # what RSS_BOUND_MIB's docstring claims: 32 B per step (one Python float in a list)
    # fails a 10-minute soak sampled every 5 s; the in-RAM step log of old (40 B + 2 x 33 B
    # per step) fails it by far, one spill block touched after the warm-up (1 MiB) passes
    def run(per_step: float) -> dict[str, Any]:
        samples = [
            {'t': t, 'rss_kib': {'plant': 50 * 1024 + per_step * t / H / 1024}, 'steps': t / H}
            for t in np.arange(0.0, 601.0, 5.0)
        ]
        return soak._memory(samples, 600.0, 1 / H)['plant']

    leak = run(32.0)
    assert not leak['ok'] and leak['growth_bytes_per_step'] == pytest.approx(32.0, rel=1e-9)
    assert leak['growth_mib'] == pytest.approx(32 * 530_000 / 2**20, rel=1e-9)  # 60 .. 590 s
    assert not run(106.0)['ok']
    assert run(1.0 * 2**20 / 530_000)['ok']


@pytest.mark.fast_faults
def test_memory_slope_is_judged_in_runs_of_15_minutes_or_more() -> None:
    # issue 13: every node's RSS slope after the warm-up <= 0.02 MiB/min; a 30-minute soak
    # sampled every 5 s, one node growing 0.03 MiB/min (what mcap's chunk index list did),
    # one 0.01 MiB/min, one flat but for a 1 MiB arena touched at the end of the warm-up
    def samples(minutes: float) -> list[dict[str, Any]]:
        out = []
        for t in np.arange(0.0, minutes * 60 + 1, 5.0):
            rss = {
                'recorder': 50 * 1024 + 0.03 * 1024 * t / 60,
                'monitor': 50 * 1024 + 0.01 * 1024 * t / 60,
                'plant': 50 * 1024 + (1024 if t >= 181 else 0),
            }
            out.append({'t': float(t), 'rss_kib': rss, 'steps': t / H})
        return out

    mem = soak._memory(samples(30.0), 1800.0, 1 / H)
    assert mem['recorder']['slope_mib_per_min'] == pytest.approx(0.03, rel=1e-6)
    assert mem['recorder']['growth_mib'] < soak.RSS_BOUND_MIB  # 0.8 MiB: only the slope fails
    assert not mem['recorder']['ok'] and not mem['recorder']['slope_ok']
    assert mem['monitor']['ok'] and mem['plant']['ok']
    assert mem['recorder']['slope_bound'] == '<= 0.02 MiB/min'
    short = soak._memory(samples(10.0), 600.0, 1 / H)  # reported, not judged
    assert short['recorder']['ok'] and not short['recorder']['slope_judged']
    assert short['recorder']['slope_mib_per_min'] == pytest.approx(0.03, rel=1e-6)


@pytest.mark.fast_faults
def test_memory_is_judged_while_the_loop_runs() -> None:
    # the plant's end-of-run report reads its whole record back once (after the loop): the
    # samples once it reported its last step, and the last sample, are not judged
    samples = _samples({'plant': 0.0, 'monitor': 0.0}, 100.0)
    samples[-1]['rss_kib']['plant'] += 50 * 1024  # all 100 000 steps done
    samples[-2]['rss_kib']['plant'] += 50 * 1024  # caught during the report
    samples[-3]['rss_kib']['monitor'] += 50 * 1024  # a running sample: judged
    mem = soak._memory(samples, 100.0, 1 / H)
    assert mem['plant']['ok'] and mem['plant']['growth_mib'] == 0.0
    assert not mem['monitor']['ok']
    assert 'error' in soak._memory(samples[:12], 100.0, 1 / H)  # t <= 11 s: one judged sample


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
    # missed steps creeping up: 0 % in the first tenth, 10 % in the last -- judged only on
    # minute-long tenths (a 10-minute soak), not on this 20 s run
    samples = _samples({'plant': 0.0}, 20.0)
    for s in samples:
        s['missed'] = 0.0 if s['t'] < 18 else (s['t'] - 18) / H * 0.10
    creep = soak._drift(dict(fig, samples=samples), H)
    assert creep['ok'] and not creep['missed_rate_judged']
    assert creep['missed_rate_last'] == pytest.approx(0.10, rel=1e-9)
    n10 = 600_000
    long = {
        'minutes': 10.0,
        'plant': {'steps': n10, 'counters': {}},
        'samples': [
            {
                't': t,
                'rss_kib': {},
                'steps': t / H,
                'missed': 0.0 if t < 540 else (t - 540) / H * 0.1,
            }
            for t in np.arange(0.0, 601.0, 5.0)
        ],
        'step_s': np.arange(n10) * H,
    }
    assert not soak._drift(long, H)['ok']


@pytest.mark.fast_faults
def test_lockstep_throughput_from_the_samples() -> None:
    # 3000 steps/s for 100 s, slowing to 2000 steps/s in the last 20 s, then the loop is done
    # (the samples after the last step do not count; nor the one that first sees it: the
    # rate runs to the last sample of the running loop, t = 119 s)
    samples = []
    for t in np.arange(0.0, 131.0, 1.0):
        k = 3000 * min(t, 100) + 2000 * min(max(t - 100, 0), 20)
        samples.append({'t': float(t), 'rss_kib': {}, 'steps': float(k), 'missed': math.nan})
    th = soak._throughput(samples)
    assert th['steps_per_s'] == pytest.approx((3000 * 100 + 2000 * 19) / 119, rel=1e-12)
    assert th['steps_per_s_first_tenth'] == pytest.approx(3000.0, rel=1e-12)
    assert th['steps_per_s_last_tenth'] == pytest.approx(2000.0, rel=1e-12)
    assert 'error' in soak._throughput(samples[:3])


@pytest.mark.fast_faults
def test_check_bag_runs_check_in_a_child_and_measures_it(tmp_path: Path) -> None:
    from tests.offline.synth import write_simulated_bag

    bag = write_simulated_bag('large_step', tmp_path, 'bag', duration=2.0)
    b = soak.check_bag(bag)
    assert b['passed'] is True and b['exit_status'] == 0 and b['samples'] == 2000
    assert b['checks']['integrity'].startswith('pass')
    assert b['bag_bytes'] == sum(f.stat().st_size for f in bag.iterdir())
    # the child's own peak, not this process's: a Python with numpy and the package loaded
    # holds tens of MiB, and 2000 samples add well under one
    assert 20 < b['check_max_rss_mib'] < 1024 and b['check_s'] > 0
    broken = tmp_path / 'empty'
    broken.mkdir()
    nb = soak.check_bag(broken)
    assert nb['passed'] is False and nb['exit_status'] != 0 and nb['error']


def _run_soak(out: Path, *args: str) -> dict[str, Any]:
    """``python -m tools.faults.soak ARGS --sample-every 1 --out OUT --json``: its verdicts,
    with its exit status as ``returncode``."""
    p = subprocess.run(
        [
            *(sys.executable, '-m', 'tools.faults.soak', *args),
            *('--sample-every', '1', '--out', str(out), '--json'),
        ],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    require(p.stdout, p.stderr[-2000:])
    v: dict[str, Any] = json.loads(p.stdout)
    v['returncode'] = p.returncode
    return v


@pytest.mark.ros
def test_lockstep_soak_smoke(tmp_path: Path) -> None:
    """``python -m tools.faults.soak --lockstep-samples 20000``: full speed, nothing lost."""
    v = _run_soak(tmp_path / 'soak', '--lockstep-samples', '20000')
    report('soak smoke lockstep 20000', **{k: v[k] for k in ('memory', 'drift', 'bag')})
    d, b = v['drift'], v['bag']
    assert d['steps'] == d['steps_target'] == 20_000 and d['steps_per_s'] > 0
    assert b['passed'] is True and b['samples'] == 20_000, json.dumps(b, indent=1)
    assert b['checks']['integrity'].startswith('pass')  # every topic, every sample
    assert v['verdicts']['memory'] is True, json.dumps(v['memory'], indent=1)
    assert v['returncode'] == 0


@pytest.fixture(scope='module')
def smoke(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """``python -m tools.faults.soak --minutes 0.333`` (20 s), as ``make soak`` runs it."""
    v = _run_soak(tmp_path_factory.mktemp('soak') / 'soak', '--minutes', str(20 / 60))
    report('soak smoke 20 s', **{k: v[k] for k in ('memory', 'drift', 'bag', 'realtime')})
    return v


@pytest.mark.ros
def test_soak_smoke_memory_is_bounded(smoke: dict[str, Any]) -> None:
    assert set(smoke['memory']) == {'plant', 'controller', 'reference', 'monitor', 'recorder'}
    assert smoke['verdicts']['memory'] is True, json.dumps(smoke['memory'], indent=1)


@pytest.mark.ros
def test_soak_smoke_has_no_missed_step_drift(smoke: dict[str, Any]) -> None:
    d = smoke['drift']
    assert d['steps'] == d['steps_target'] == 20_000
    assert smoke['verdicts']['drift'] is True, json.dumps(d, indent=1)


@pytest.mark.ros
def test_soak_smoke_bag_passes_check(smoke: dict[str, Any]) -> None:
    # real time: the states the controller skipped are missed steps (a figure), not holes
    assert smoke['verdicts']['bag'] is True, json.dumps(smoke['bag'], indent=1)
    checks = smoke['bag']['checks']
    assert checks['integrity'].startswith('pass') and checks['real time'].startswith('pass')
    settle = checks['settling']
    if settle.startswith('pass'):  # seconds after the first sample, not an epoch stamp
        assert float(settle.split(' at ')[1].split(' s')[0]) < 20.0, settle
    assert smoke['returncode'] == 0


# -- found by the 10-minute soak ------------------------------------------------------------
def _underflowing_samples(n: int = 8) -> list[list[float]]:
    """``/controller/state`` values of settled states scaled until V underflows (subnormal),
    chosen where the monitor's arithmetic gives dV/dt > tol = 0: what a long run reaches."""
    from servo_ros.core.certify import PMethod, loop_lyapunov
    from servo_ros.core.config import load_scenario
    from servo_ros.core.loop import X2_SCALE, LoopModel, analysis_state
    from servo_ros.core.signals import controller_state_names

    scn = load_scenario('large_step', duration=2.0)
    loop = scn.loop
    lyap, model = loop_lyapunov(loop, PMethod.EQ26), LoopModel(loop)
    tr = soak_sim(scn)
    eps = float(np.finfo(np.float64).eps)
    nl = loop.derivative.n_states
    out = []
    for scale in np.geomspace(1e-160, 1e-162, 2000):
        x = tr.x[-1] / np.max(np.abs(tr.x[-1])) * scale
        delta, rate = x[0] / loop.effective_kg, x[1] / X2_SCALE
        X = analysis_state(loop, delta=delta, omega=rate, u_c=x[2], lead=tuple(x[3:]))[None, :]
        f = model.field(X)
        dv = lyap.dVdt(X, lambda _x, f=f: f)[0]
        tol = 4.0 * X.shape[1] * eps * (np.abs(X) @ np.abs(lyap.P) @ np.abs(f).T).item()
        if dv > tol:
            names = controller_state_names(nl)
            vals = dict.fromkeys(names, 0.0)
            vals.update({'u_c': x[2], 'delta': delta, 'delta_rate': rate})
            vals.update({f'q{i + 1}': x[3 + i] for i in range(nl)})
            out.append([vals[k] for k in names])
            if len(out) == n:
                break
    return out


def soak_sim(scn: Any) -> Any:
    from servo_ros.core.simulate import simulate

    return simulate(
        scn.loop, theta0=scn.theta0, omega0=scn.omega0, profile=scn.profile, duration=2.0
    )


@pytest.mark.ros
def test_monitor_raises_no_alarm_when_the_state_underflows(tmp_path: Path) -> None:
    from sensor_msgs.msg import JointState

    from servo_ros.core.signals import controller_state_names
    from servo_ros.interface import CONTROLLER_STATE
    from servo_ros.ros.launcher import LoopRun
    from servo_ros.ros.qos import STEP_QOS, set_stamp
    from servo_ros.ros.run_options import RunOptions
    from tests.faults.helpers import ERROR, value, wait_for

    rows = _underflowing_samples()
    require(len(rows) == 8, 'no underflowing samples found')  # the test bites
    opts = RunOptions(scenario='large_step', nodes=('monitor', 'plant'), run_dir=tmp_path / 'run')
    with LoopRun(opts) as lr:
        pub = lr.probe.create_publisher(JointState, CONTROLLER_STATE, STEP_QOS)
        wait_for(lr, lambda: value(lr, 'monitor', 'ready') == 'true', 60, 'the monitor')
        m = JointState(name=list(controller_state_names(5)))
        m.header.frame_id = 'turntable'
        for k, row in enumerate(rows):
            set_stamp(m.header.stamp, k * 1_000_000)
            m.position = row
            pub.publish(m)
        wait_for(
            lr, lambda: value(lr, 'monitor', 'count.samples') == '8', 30, 'the samples judged'
        )
        st = lr.status['monitor']
    assert st.level != ERROR, st.message
