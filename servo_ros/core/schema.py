"""Every parameter of servo_ros, once: name, default, range, unit and which node reads it.

The YAML loader validates files against this table and the nodes declare their ROS
parameters (with descriptors and ranges) from it, so the two can never drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass

from servo_ros.interface import CLOCK, CONTROLLER_STATE

__all__ = ['NODES', 'PARAMETERS', 'ParamSpec', 'Value', 'spec', 'specs_for']

Value = float | int | bool | str | tuple[float, ...]

NODES = ('plant', 'controller', 'monitor', 'reference', 'recorder', 'bridge')
"""Node names; ``'/**'`` (every node) is used for the loop parameters."""

LOOP = ('plant', 'controller', 'monitor')


@dataclass(frozen=True)
class ParamSpec:
    """One parameter.

    Attributes
    ----------
    name : str
        ROS parameter name.
    default : Value
        Default value; its Python type is the parameter type.
    unit : str
        Unit in brackets for the docs, e.g. ``'[rad]'`` (``''`` if none).
    doc : str
        One-line description.
    nodes : tuple of str
        Nodes that declare it.
    lo, hi : float or None
        Inclusive range for numbers.
    choices : tuple of str
        Allowed values for strings ( empty: any string).
    runtime : bool
        Whether it may change at runtime through a parameter set request.
    """

    name: str
    default: Value
    unit: str
    doc: str
    nodes: tuple[str, ...]
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    runtime: bool = False


_L = NODES
_LP = LOOP
PARAMETERS: tuple[ParamSpec, ...] = (
    # -- timing (every node) -------------------------------------------------------------
    ParamSpec(
        'sample_period', 0.001, '[s]', 'controller and plant sample period h', _L, 1e-5, 0.1
    ),
    ParamSpec(
        'mode',
        'lockstep',
        '',
        f'lockstep (plant owns /{CLOCK}) or realtime',
        _L,
        choices=('lockstep', 'realtime'),
    ),
    ParamSpec(
        'duration', 5.0, '[s]', 'run length (sim time in lockstep, wall in realtime)', _L, 0.0, 1e6
    ),
    ParamSpec('scenario', 'default', '', 'scenario name, for the records', _L),
    # -- plant -----------------------------------------------------------------------------
    ParamSpec(
        'km_over_j', 0.46, '[rad/(s^2 V)]', 'torque constant over inertia Km/J', _LP, 1e-6, 1e6
    ),
    ParamSpec('drive_limit', 6.0, '[V]', 'power-stage saturation of the drive', _LP, 1e-6, 1e3),
    ParamSpec('initial_theta', 0.0, '[rad]', 'table angle at switch-on', ('plant',), -10.0, 10.0),
    ParamSpec(
        'initial_omega', 0.0, '[rad/s]', 'table rate at switch-on', ('plant',), -100.0, 100.0
    ),
    ParamSpec(
        'watchdog_timeout',
        0.05,
        '[s]',
        'drive goes to zero after this long without a valid command (wall time)',
        ('plant',),
        1e-4,
        60.0,
        runtime=True,
    ),
    # -- controller ------------------------------------------------------------------------
    ParamSpec(
        'allocation',
        'integral_first',
        '',
        'gain allocation (Wang 1979)',
        _LP,
        choices=('integral_first', 'conventional'),
    ),
    ParamSpec(
        'kg', 356.0, '[V/rad]', 'sensor and signal-amplifier gain Kg', _LP, 1e-6, 1e9, runtime=True
    ),
    ParamSpec(
        'amplifier_limit',
        10.0,
        '[V]',
        'signal-amplifier linear range',
        _LP,
        1e-6,
        1e3,
        runtime=True,
    ),
    ParamSpec(
        'derivative', 'lead', '', 'derivative correction', _LP, choices=('lead', 'ideal_pd')
    ),
    ParamSpec('td', 0.1, '[s]', 'ideal PD time constant Td', _LP, 1e-6, 100.0, runtime=True),
    ParamSpec('lead_a', 1.68, '[-]', 'lead stage ratio a (> 1)', _LP, 1.000001, 1e4, runtime=True),
    ParamSpec(
        'lead_t', 0.0224, '[s]', 'lead stage time constant T', _LP, 1e-7, 100.0, runtime=True
    ),
    ParamSpec('lead_stages', 5, '[-]', 'number of identical lead stages n', _LP, 1, 12),
    ParamSpec(
        'integral_gain',
        200.0,
        '[V/V]',
        'integral-correction static gain K',
        _LP,
        1e-6,
        1e6,
        runtime=True,
    ),
    ParamSpec(
        'tau_zero',
        0.22,
        '[s]',
        'integral-correction zero R2C (also clamp relaxation)',
        _LP,
        1e-6,
        1e4,
        runtime=True,
    ),
    ParamSpec('tau_pole', 22.0, '[s]', 'integral-correction pole', _LP, 1e-6, 1e6, runtime=True),
    ParamSpec(
        'integral_clamp',
        6.0,
        '[V]',
        'integral-correction output clamp',
        _LP,
        1e-6,
        1e3,
        runtime=True,
    ),
    ParamSpec(
        'integral_form',
        'full',
        '',
        'full G(s) or R3 neglected (eq. (4)-(5))',
        _LP,
        choices=('full', 'r3_neglected'),
    ),
    ParamSpec(
        'discretization', 'tustin', '', 'lead discretisation', _LP, choices=('tustin', 'zoh')
    ),
    ParamSpec('prewarp_frequency', 35.0, '[rad/s]', 'Tustin prewarping frequency', _LP, 1e-3, 1e5),
    ParamSpec('computation_delay', False, '', 'apply each command one sample late', _LP),
    ParamSpec(
        'design_crossover', 35.0, '[rad/s]', 'design target: gain crossover', _LP, 1e-3, 1e5
    ),
    ParamSpec('design_phase_margin', 65.0, '[deg]', 'design target: phase margin', _LP, 1.0, 89.0),
    ParamSpec(
        'stale_timeout',
        0.05,
        '[s]',
        'controller holds a safe output when the state is older than this (wall time)',
        ('controller',),
        1e-4,
        60.0,
        runtime=True,
    ),
    # -- reference -------------------------------------------------------------------------
    ParamSpec(
        'profile',
        'hold',
        '',
        'reference profile',
        ('reference',),
        choices=('hold', 'step', 'ramp', 'sine', 'sines', 'table'),
    ),
    ParamSpec(
        'offset', 0.0, '[rad]', 'reference offset / hold value', ('reference',), -10.0, 10.0
    ),
    ParamSpec(
        'amplitude', 0.0, '[rad]', 'step height or sine amplitude', ('reference',), -10.0, 10.0
    ),
    ParamSpec('rate', 0.0, '[rad/s]', 'ramp rate', ('reference',), -100.0, 100.0),
    ParamSpec('frequency', 1.0, '[Hz]', 'sine frequency', ('reference',), 1e-6, 1e3),
    ParamSpec('start', 0.0, '[s]', 'when the step/ramp/sine starts', ('reference',), 0.0, 1e9),
    ParamSpec(
        'sines',
        (),
        '[rad, Hz, rad]*',
        'sum of sines: flat list of (amplitude, frequency, phase) triples',
        ('reference',),
    ),
    ParamSpec('csv_path', '', '', 'CSV table of (t [s], theta [rad])', ('reference',)),
    ParamSpec(
        'tracking_eps_r', 0.01, '[-]', 'Han 1999 relative error eps_r', ('reference',), 1e-6, 1.0
    ),
    ParamSpec(
        'tracking_period',
        2.0,
        '[s]',
        'Han 1999 interval l for the Fourier figures',
        ('reference',),
        1e-3,
        1e6,
    ),
    # -- monitor ---------------------------------------------------------------------------
    ParamSpec(
        'lyapunov',
        'eq26',
        '',
        'P from eigenvectors (eq. 26) or a Lyapunov equation',
        ('monitor',),
        choices=('eq26', 'lyapunov_eq'),
    ),
    ParamSpec(
        'region_directions',
        4000,
        '[-]',
        'directions sampled for c*',
        ('monitor',),
        100,
        10_000_000,
    ),
    ParamSpec(
        'leave_tolerance',
        1e-6,
        '[-]',
        'relative V tolerance before leaving the region is an alarm',
        ('monitor',),
        0.0,
        1.0,
    ),
    ParamSpec(
        'state_reliability',
        'reliable',
        '',
        f'QoS reliability of the /{CONTROLLER_STATE} subscription',
        ('monitor',),
        choices=('reliable', 'best_effort'),
    ),
    # -- recorder --------------------------------------------------------------------------
    ParamSpec('bag_path', '', '', 'bag directory to write', ('recorder',)),
    ParamSpec('overwrite', False, '', 'replace an existing bag', ('recorder',)),
    ParamSpec(
        'chunk_size', 1_048_576, '[B]', 'MCAP chunk size bound', ('recorder',), 1024, 1 << 30
    ),
    ParamSpec(
        'chunk_interval', 1.0, '[s]', 'MCAP chunk time bound (wall)', ('recorder',), 0.01, 3600.0
    ),
    # -- bridge (Foxglove WebSocket server) --------------------------------------------------
    ParamSpec(
        'foxglove_port',
        8765,
        '',
        'Foxglove WebSocket port (0: any free one)',
        ('bridge',),
        0,
        65535,
    ),
    ParamSpec(
        'foxglove_address',
        '127.0.0.1',
        '',
        'address the WebSocket server binds (not loopback: no authentication, a warning)',
        ('bridge',),
    ),
    ParamSpec('tls_cert', '', '', 'PEM certificate file: wss:// only (with tls_key)', ('bridge',)),
    ParamSpec('tls_key', '', '', 'PEM PKCS#8 private key file of tls_cert', ('bridge',)),
    ParamSpec(
        'client_backlog',
        1024,
        '[messages]',
        'messages queued per client; a slower client loses the oldest',
        ('bridge',),
        16,
        1_000_000,
    ),
)

_BY_NAME = {p.name: p for p in PARAMETERS}


def spec(name: str) -> ParamSpec:
    """The spec of ``name`` (KeyError if unknown)."""
    return _BY_NAME[name]


def specs_for(node: str) -> tuple[ParamSpec, ...]:
    """Parameters declared by ``node``."""
    return tuple(p for p in PARAMETERS if node in p.nodes)
