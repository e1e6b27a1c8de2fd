"""A recorded run aligned on the plant's samples, with what ``check`` and ``report`` derive.

:func:`align` builds it once from a decoded bag (:class:`~servo_ros.offline.record.RunRecord`):
the loop that produced it, the angle, reference and error, the state in the Wang 1979
analysis coordinates, V recomputed from it, the published monitor series, the drive and
the saturation flags.  :mod:`~servo_ros.offline.checks` judges it and
:mod:`~servo_ros.offline.report` draws it; neither derives these again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import yaml
from numpy.typing import NDArray

from servo_ros.core.certify import PMethod, loop_lyapunov
from servo_ros.core.config import load_scenario, loop_params
from servo_ros.core.loop import X2_SCALE
from servo_ros.core.lyapunov import LyapunovFunction
from servo_ros.core.params import LoopParams
from servo_ros.core.schema import spec
from servo_ros.core.verdict import moving
from servo_ros.errors import BagFormatError, ConfigError
from servo_ros.offline.record import RunRecord

__all__ = ['AlignedRun', 'align', 'column', 'flag', 'loop_of', 'runs']

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


def loop_of(rec: RunRecord, *, scenario: str | None = None) -> tuple[LoopParams, str]:
    """The loop that produced ``rec``: recorded parameters, else the recorded scenario.

    Raises
    ------
    BagFormatError
        The recorded parameters are not a mapping.
    ConfigError
        The bag names no scenario and none is given.
    """
    raw = rec.custom_data.get('servo_ros.loop')
    name = scenario or rec.custom_data.get('servo_ros.scenario', '')
    if raw and scenario is None:
        values = yaml.safe_load(raw)
        if not isinstance(values, dict):
            msg = f'{rec.bag}: custom_data servo_ros.loop is not a parameter mapping'
            raise BagFormatError(msg)
        full = {p: spec(p).default for p in values}
        full.update(values)
        base = dict(load_scenario('default').values['controller'])
        base.update(full)
        return loop_params(base), name or 'recorded'
    if not name:
        msg = f'{rec.bag}: the bag names no scenario; pass --scenario'
        raise ConfigError(msg)
    return load_scenario(name).loop, name


def column(rec: RunRecord, role: str, name: str) -> F64 | None:
    """Joint ``name`` of topic ``role`` on the plant's samples (NaN where the topic has no
    message with that stamp); None when the topic or the joint was not recorded."""
    js = rec.topics.get(role)
    if js is None or name not in js.names:
        return None
    return rec.column(role, js.names.index(name))


def flag(*cols: F64 | None) -> B | None:
    """The first column with a finite value as booleans (``> 0.5``); None if there is none."""
    for c in cols:
        if c is not None and np.any(np.isfinite(c)):
            out: B = np.nan_to_num(c) > 0.5
            return out
    return None


def runs(flags: B) -> list[tuple[int, int]]:
    """Maximal runs of True as half-open index intervals ``[start, stop)``."""
    f = np.concatenate(([False], np.asarray(flags, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(f.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


@dataclass(frozen=True)
class AlignedRun:
    """A run on the plant's samples: every series has one entry per sample.

    Attributes
    ----------
    rec : RunRecord
        The decoded bag.
    loop : LoopParams
        The loop that produced it (:func:`loop_of`).
    scenario : str
        Its scenario name (recorded, or given).
    t : ndarray
        Time since the first sample [s].
    theta, omega : ndarray
        Table angle [rad] and rate [rad/s].
    theta_ref, omega_ref : ndarray
        Reference angle [rad] and rate [rad/s] (0 where not recorded).
    error : ndarray
        ``theta - theta_ref`` [rad].
    reference_recorded : bool
        Whether the reference topic was recorded.
    lyap : LyapunovFunction
        V of the loop (Wang 1979, eq. (26) P), in analysis coordinates.
    X : ndarray, shape (N, 3 + n_lead)
        Analysis coordinates (Wang 1979, eq. (13), error form: ``x1 = Kg (theta -
        theta_ref)``, ``x2 = 10 (omega - omega_ref)``, then ``u_c`` and the lead states
        ``q1..``); NaN where the controller state was not recorded.
    controller_recorded : bool
        Every controller state column (``u_c``, ``q1..``) was recorded.
    v_recomputed : ndarray or None
        V [-] of the rows of ``X`` that are finite (NaN elsewhere); None when the controller
        state was not recorded.
    v_published, c_star_published, dvdt_model, dvdt_measured : ndarray or None
        The monitor's V [-], c* [-], model dV/dt and measured dV/dt [1/s].
    u_amp, u2 : ndarray or None
        Signal amplifier and integral-stage outputs [V].
    drive : ndarray or None
        The commanded drive [V]: the command topic, else the controller's ``drive``.
    amp_saturated, integral_clamped, power_saturated : ndarray of bool or None
        Saturation flags per stage (the power stage from the drive if not published).
    moving : bool
        The reference moves (a tracking run).
    """

    rec: RunRecord
    loop: LoopParams
    scenario: str
    t: F64
    theta: F64
    omega: F64
    theta_ref: F64
    omega_ref: F64
    error: F64
    reference_recorded: bool
    lyap: LyapunovFunction
    X: F64
    controller_recorded: bool
    v_recomputed: F64 | None
    v_published: F64 | None
    c_star_published: F64 | None
    dvdt_model: F64 | None
    dvdt_measured: F64 | None
    u_amp: F64 | None
    u2: F64 | None
    drive: F64 | None
    amp_saturated: B | None
    integral_clamped: B | None
    power_saturated: B | None
    moving: bool

    @property
    def hidden_known(self) -> bool:
        """Whether x3.. (integral and lead capacitors) were recorded at every sample."""
        return bool(np.all(np.isfinite(self.X[:, 2:])))

    @property
    def c_star(self) -> float | None:
        """The largest c* the monitor published, None if it published none."""
        c = self.c_star_published
        return float(np.nanmax(c)) if c is not None and np.any(np.isfinite(c)) else None

    def col(self, role: str, name: str) -> F64 | None:
        """:func:`column` of this run."""
        return column(self.rec, role, name)


def _drive(rec: RunRecord) -> F64 | None:
    drive = column(rec, 'command', 'table') if 'command' in rec.topics else None
    if drive is None or not np.any(np.isfinite(drive)):
        js = rec.topics.get('command')
        drive = rec.column('command', 0, 'effort') if js and js.effort.shape[1] else None
    if drive is None or not np.any(np.isfinite(drive)):
        drive = column(rec, 'controller', 'drive')
    return drive


def align(rec: RunRecord, *, scenario: str | None = None) -> AlignedRun:
    """Align and derive a decoded run (see :class:`AlignedRun`).

    Raises
    ------
    BagFormatError, ConfigError
        As :func:`loop_of`.
    """
    loop, name = loop_of(rec, scenario=scenario)
    n = int(rec.stamps.size)
    js = rec.topics['state']
    theta = js.column('table', 'position')
    omega = js.column('table', 'velocity')
    ref = column(rec, 'reference', 'table')
    rjs = rec.topics.get('reference')
    theta_ref = np.where(np.isnan(ref), 0.0, ref) if ref is not None else np.zeros(n)
    omega_ref = np.zeros(n)
    if rjs is not None and rjs.velocity.shape[1]:
        omega_ref = rec.column('reference', 0, 'velocity')
        omega_ref[~rec.rows('reference')[1]] = 0.0
    err = theta - theta_ref
    lyap = loop_lyapunov(loop, PMethod.EQ26)
    nl = loop.derivative.n_states
    X = np.full((n, 3 + nl), np.nan)
    X[:, 0] = loop.effective_kg * err
    X[:, 1] = X2_SCALE * (omega - omega_ref)
    cols = [column(rec, 'controller', c) for c in ('u_c', *(f'q{j + 1}' for j in range(nl)))]
    for i, c in enumerate(cols):
        if c is not None:
            X[:, 2 + i] = c
    recorded = all(c is not None for c in cols)
    v_rec = None
    if recorded:
        ok = np.all(np.isfinite(X), axis=1)
        v_rec = np.full(n, np.nan)
        v_rec[ok] = lyap.V(X[ok])
    drive = _drive(rec)
    power = flag(column(rec, 'lyapunov', 'power_saturated'))
    if power is None and drive is not None:
        power = np.abs(np.nan_to_num(drive)) > loop.plant.drive_limit
    dvm = column(rec, 'lyapunov', 'dVdt_measured')
    return AlignedRun(
        rec=rec,
        loop=loop,
        scenario=name,
        t=(rec.stamps - (rec.stamps[0] if n else 0)).astype(np.float64) * 1e-9,
        theta=theta,
        omega=omega,
        theta_ref=theta_ref,
        omega_ref=omega_ref,
        error=err,
        reference_recorded=ref is not None,
        lyap=lyap,
        X=X,
        controller_recorded=recorded,
        v_recomputed=v_rec,
        v_published=column(rec, 'lyapunov', 'V'),
        c_star_published=column(rec, 'lyapunov', 'c_star'),
        dvdt_model=column(rec, 'lyapunov', 'dVdt_model'),
        dvdt_measured=dvm if dvm is not None and np.any(np.isfinite(dvm)) else None,
        u_amp=column(rec, 'controller', 'u_amp'),
        u2=column(rec, 'controller', 'u2'),
        drive=drive,
        amp_saturated=flag(
            column(rec, 'controller', 'amp_saturated'), column(rec, 'lyapunov', 'amp_saturated')
        ),
        integral_clamped=flag(
            column(rec, 'controller', 'integral_clamped'),
            column(rec, 'lyapunov', 'integral_clamped'),
        ),
        power_saturated=power,
        moving=ref is not None and moving(theta_ref),
    )
