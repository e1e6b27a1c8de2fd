"""converged: settled (regulation) or within the Han 1999 bound plus the transient (tracking)."""

from __future__ import annotations

import numpy as np

from servo_ros.core.config import load_scenario
from servo_ros.core.simulate import simulate
from servo_ros.core.verdict import moving, scenario_converged, tracking_verdict, transient_gain


def _run(name: str, duration: float) -> tuple[object, object]:
    s = load_scenario(name, duration=duration)
    tr = simulate(s.loop, theta0=s.theta0, omega0=s.omega0, profile=s.profile, duration=duration)
    return s, tr


def test_tracking_run_converges_and_a_worse_loop_does_not() -> None:
    s, tr = _run('sine_tracking', 3.0)
    ok, v = scenario_converged(s, tr.t, tr.error, tr.theta_ref)  # type: ignore[attr-defined]
    assert ok and v is not None
    # the same error 10 % larger on the last interval is beyond bound + allowance: the
    # allowance (transient left after 2 s) is ~5 % of the bound here
    assert v.allowance < 0.1 * v.predicted
    worse = tracking_verdict(s.loop, 1.1 * tr.error, v.predicted, v.window_s)  # type: ignore[attr-defined]
    assert worse is not None and not worse.ok


def test_regulation_uses_the_settling_band() -> None:
    s, tr = _run('large_step', 3.0)
    assert not moving(tr.theta_ref)  # type: ignore[attr-defined]
    assert scenario_converged(s, tr.t, tr.error, tr.theta_ref) == (True, None)  # type: ignore[attr-defined]
    s, tr = _run('conventional', 3.0)
    assert scenario_converged(s, tr.t, tr.error, tr.theta_ref)[0] is False  # type: ignore[attr-defined]


def test_transient_gain_is_the_norm_not_the_spectral_radius() -> None:
    loop = load_scenario('large_step').loop
    from servo_ros.core.loop import discrete_closed_loop_matrix

    a = discrete_closed_loop_matrix(loop)
    rho = float(np.max(np.abs(np.linalg.eigvals(a))))
    g = transient_gain(loop, 1000, 1000)
    assert g == np.linalg.norm(np.linalg.matrix_power(a, 1000), 2)
    assert g > 10 * rho**1000  # far from normal: the radius would understate the transient
    assert transient_gain(loop, 1000, 1200) >= g
