"""Names of the named-signal topics (JointState used as a stamped signal carrier).

One place for the layouts that the nodes publish and the offline tools decode.
"""

from __future__ import annotations

__all__ = ['LYAPUNOV_NAMES', 'TABLE', 'controller_state_names']

TABLE = 'table'
"""Joint name of the turntable on ``/turntable/*`` and ``/reference``."""

LYAPUNOV_NAMES = (
    'V',
    'dVdt_model',
    'dVdt_measured',
    'c_star',
    'inside',
    'saturated',
    'amp_saturated',
    'integral_clamped',
    'power_saturated',
    'dVdt_tolerance',
)
"""``/monitor/lyapunov`` entries (``position[]``; flags as 0/1)."""


def controller_state_names(n_lead: int) -> tuple[str, ...]:
    """``/controller/state`` entries for ``n_lead`` lead stages (``position[]``; flags 0/1)."""
    lead = tuple(f'q{i + 1}' for i in range(n_lead))
    return (
        'u_amp',
        'u1',
        'u2',
        'u_c',
        *lead,
        'amp_saturated',
        'integral_clamped',
        'delta',
        'delta_rate',
        'drive',
    )
