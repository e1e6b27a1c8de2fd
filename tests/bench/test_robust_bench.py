"""The robustness bench runs on every layout and each gives the single-process figures."""

from __future__ import annotations

from servo_ros.core.config import load_scenario
from tools.bench.robust_bench import bench_box, sweep_rates


def test_bench_box_has_2_8_corners() -> None:
    assert bench_box(load_scenario('large_step')).corners().shape == (256, 8)


def test_sweep_rates_identical_on_every_layout() -> None:
    out = sweep_rates(trajectories=300, duration=0.05, workers=2)
    layouts = [k for k, v in out.items() if isinstance(v, dict)]
    assert layouts == ['single_process', 'local_processes', 'dask_local_cluster_2']
    assert out['local_workers'] == 2
    for k in layouts:
        assert out[k]['identical_to_single_process'] is True, k
        assert out[k]['missing'] == 0 and out[k]['trajectories_per_s'] > 0
