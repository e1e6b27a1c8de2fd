"""A recorded run as arrays: every topic of the loop decoded and aligned on the plant's samples."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from servo_ros.bag import BagReader, info, log_order
from servo_ros.cdr import (
    JointStates,
    decode_clock,
    decode_diagnostic_array,
    decode_diagnostic_status,
    decode_joint_states,
    join_joint_states,
)
from servo_ros.errors import BagFormatError
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    DIAGNOSTICS,
    JOINT_STATES,
    LYAPUNOV,
    REFERENCE,
    TRACKING,
    resolve,
    status_name,
    status_node,
)

__all__ = ['TOPICS', 'RunRecord', 'load_run', 'topics_in']

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

_ROLES = {
    'state': JOINT_STATES,
    'command': COMMAND,
    'controller': CONTROLLER_STATE,
    'reference': REFERENCE,
    'lyapunov': LYAPUNOV,
    'diagnostics': DIAGNOSTICS,
    'clock': CLOCK,
    'tracking': TRACKING,
}


def topics_in(namespace: str = '/') -> dict[str, str]:
    """The recorded topic of each role for a loop in ``namespace`` (absolute names)."""
    return {role: resolve(name, namespace) for role, name in _ROLES.items()}


TOPICS = topics_in('/')
"""The roles' topics of a loop in the root namespace."""
_JS = ('state', 'command', 'controller', 'reference', 'lyapunov')


BATCH = 16_384
"""Payloads of a topic decoded together: the bytes of at most this many messages per topic
are held at a time, so loading needs the memory of the decoded columns (and of one field
while the batches are joined), not of every payload as a bytes object."""
_DECODERS: dict[str, Callable[[Sequence[bytes]], Any]] = {
    **dict.fromkeys(_JS, decode_joint_states),
    'clock': decode_clock,
}


@dataclass
class _Stream:
    """One role's messages while a bag is read: decoded batches, or raw for the rare topics."""

    decode: Callable[[Sequence[bytes]], Any] | None
    decoded: list[Any] = field(default_factory=list)
    raw: list[bytes] = field(default_factory=list)
    logs: list[I64] = field(default_factory=list)
    _log: I64 | None = None

    def add(self, payloads: list[bytes], log_time_ns: I64) -> None:
        self.raw.extend(payloads)
        self.logs.append(log_time_ns)
        if self.decode is not None and len(self.raw) >= BATCH:
            self.flush()

    def flush(self) -> None:
        if self.decode is not None and self.raw:
            self.decoded.append(self.decode(self.raw))
            self.raw = []

    def log_time(self) -> I64:
        if self._log is None:
            self._log = np.concatenate(self.logs) if self.logs else np.zeros(0, np.int64)
            self.logs = [self._log]
        return self._log


def _read(reader: BagReader, roles: dict[str, str]) -> dict[str, _Stream]:
    """Every role's topic in one pass over the bag, decoded batch by batch."""
    role_of = {t: r for r, t in roles.items()}
    streams = {r: _Stream(_DECODERS.get(r)) for r in roles}
    for b in reader.batches(list(role_of)):
        streams[role_of[b.topic]].add(b.data, b.log_time_ns)
    for st in streams.values():
        st.flush()
    return streams


def _last(log_time_ns: I64) -> int:
    """Index of the newest message (log time; the last in file order among equals)."""
    return int(log_time_ns.size - 1 - np.argmax(log_time_ns[::-1]))


@dataclass(frozen=True)
class RunRecord:
    """Everything a loop bag holds, decoded.

    Attributes
    ----------
    bag : Path
        The bag directory.
    custom_data : dict
        ``metadata.yaml`` custom data (scenario, sample period, loop parameters).
    counts : dict
        Messages per topic.
    topics : dict
        Decoded JointState topics by role (``state``, ``command``, ``controller``,
        ``reference``, ``lyapunov``); a role is missing when its topic was not recorded.
    log_time_ns : dict
        Log (receive) times per role [ns].
    clock_ns : ndarray
        ``/clock`` values [ns].
    diagnostics : list
        ``(stamp_ns, statuses)`` per ``/diagnostics`` message.
    tracking : dict or None
        The Han 1999 figures of ``/reference/tracking`` (key -> value strings).
    """

    bag: Path
    custom_data: dict[str, str]
    counts: dict[str, int]
    topics: dict[str, JointStates]
    log_time_ns: dict[str, I64]
    clock_ns: I64
    diagnostics: list[tuple[int, list[dict[str, object]]]] = field(default_factory=list)
    tracking: dict[str, str] | None = None
    _rows: dict[str, tuple[NDArray[np.intp], NDArray[np.bool_]]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    @property
    def stamps(self) -> I64:
        """Plant sample stamps [ns] (``/turntable/joint_states`` header stamps, file order)."""
        return self.topics['state'].stamp_ns if 'state' in self.topics else np.zeros(0, np.int64)

    def rows(self, role: str) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """Which message of ``role`` holds each plant sample, by stamp (cached per role).

        Returns ``(index, found)``: ``index[i]`` is the row of ``role``'s columns whose stamp
        is sample ``i``'s where ``found[i]`` (0 elsewhere).
        """
        hit = self._rows.get(role)
        if hit is not None:
            return hit
        base = self.stamps
        js = self.topics.get(role)
        idx = np.zeros(base.size, dtype=np.intp)
        found = np.zeros(base.size, dtype=bool)
        if js is not None and js.stamp_ns.size and base.size:
            order = np.argsort(js.stamp_ns, kind='stable')
            st = js.stamp_ns[order]
            pos = np.clip(np.searchsorted(st, base), 0, st.size - 1)
            found = st[pos] == base
            idx[found] = order[pos[found]]
        self._rows[role] = (idx, found)
        return idx, found

    def aligned(self, role: str, field_name: str = 'position') -> tuple[F64, NDArray[np.bool_]]:
        """Values of ``role`` matched to the plant samples by stamp.

        Returns ``(values, found)``: values has one row per plant sample (NaN where the topic
        has no message with that stamp) and ``found`` flags the matched rows.
        """
        js = self.topics.get(role)
        arr_src: F64 = getattr(js, field_name) if js is not None else np.zeros((0, 0))
        idx, found = self.rows(role)
        out = np.full((idx.size, arr_src.shape[1] if arr_src.ndim == 2 else 0), np.nan)
        if js is not None and np.any(found):
            out[found] = arr_src[idx[found]]
        return out, found

    def column(self, role: str, j: int, field_name: str = 'position') -> F64:
        """Column ``j`` of ``role``'s ``field_name`` on the plant samples (NaN where none).

        What :meth:`aligned` gives for one column, without building the others.
        """
        js = self.topics[role]
        idx, found = self.rows(role)
        out = np.full(idx.size, np.nan)
        out[found] = getattr(js, field_name)[idx[found], j]
        return out

    @property
    def namespace(self) -> str:
        """The loop's ROS namespace (custom data ``servo_ros.namespace``; ``'/'`` if absent)."""
        return self.custom_data.get('servo_ros.namespace', '/')

    def ours(self, name: str) -> bool:
        """Whether the status ``name`` is of this loop's nodes (``/diagnostics`` is shared)."""
        rest = name.removeprefix(status_name(resolve('', self.namespace)))
        own = status_node(name, self.namespace) != ''
        return own or (rest != name and rest.count('/') == 1 and rest.endswith('/tracking'))

    def alarms(self) -> list[str]:
        """Distinct ERROR statuses of the loop's nodes on ``/diagnostics``: ``'name: message'``."""
        seen: dict[str, None] = {}
        for _, statuses in self.diagnostics:
            for s in statuses:
                if s['level'] == 2 and self.ours(str(s['name'])):
                    seen[f'{s["name"]}: {s["message"]}'] = None
        return list(seen)


def load_run(bag_dir: str | os.PathLike[str]) -> RunRecord:
    """Read and decode a loop bag.

    Raises
    ------
    BagError
        Missing directory.
    BagFormatError
        Truncated or foreign bag, or no ``/turntable/joint_states``.
    """
    path = Path(bag_dir)
    meta = info(path)
    names = topics_in(meta.custom_data.get('servo_ros.namespace', '/'))
    with BagReader(path) as reader:
        present = set(reader.topics)
        if names['state'] not in present:
            msg = f'{path}: not a servo_ros loop bag (no {names["state"]} topic)'
            raise BagFormatError(msg)
        streams = _read(reader, {role: t for role, t in names.items() if t in present})
        counts = dict(reader.counts())
    topics: dict[str, JointStates] = {}
    times: dict[str, I64] = {}
    for role in _JS:
        st = streams.get(role)
        if st is not None:
            order = log_order(st.log_time())
            topics[role] = join_joint_states(st.decoded, order)
            times[role] = st.log_time() if order is None else st.log_time()[order]
    clk = streams.get('clock')
    clock = np.zeros(0, np.int64)
    if clk is not None:
        clock = np.concatenate(clk.decoded) if clk.decoded else clock
        clk.decoded.clear()
        order = log_order(clk.log_time())
        clock = clock if order is None else clock[order]
    diag, trk = streams.get('diagnostics'), streams.get('tracking')
    tracking = None
    if trk is not None and trk.raw:
        st_ = decode_diagnostic_status(trk.raw[_last(trk.log_time())])
        values = st_['values']
        assert isinstance(values, dict)
        tracking = {str(k): str(v) for k, v in values.items()}
    diagnostics: list[tuple[int, list[dict[str, object]]]] = []
    if diag is not None:
        o = log_order(diag.log_time())
        raw = diag.raw if o is None else [diag.raw[i] for i in o.tolist()]
        diagnostics = [decode_diagnostic_array(b) for b in raw]
    return RunRecord(
        bag=path,
        custom_data=dict(meta.custom_data),
        counts=counts,
        topics=topics,
        log_time_ns=times,
        clock_ns=clock,
        diagnostics=diagnostics,
        tracking=tracking,
    )
