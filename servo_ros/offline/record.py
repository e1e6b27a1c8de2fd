"""A recorded run as arrays: every topic of the loop decoded and aligned on the plant's samples."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from servo_ros.bag import BagReader, info
from servo_ros.cdr import (
    JointStates,
    decode_clock,
    decode_diagnostic_array,
    decode_diagnostic_status,
    decode_joint_states,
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

    @property
    def stamps(self) -> I64:
        """Plant sample stamps [ns] (``/turntable/joint_states`` header stamps, file order)."""
        return self.topics['state'].stamp_ns if 'state' in self.topics else np.zeros(0, np.int64)

    def aligned(self, role: str, field_name: str = 'position') -> tuple[F64, NDArray[np.bool_]]:
        """Values of ``role`` matched to the plant samples by stamp.

        Returns ``(values, found)``: values has one row per plant sample (NaN where the topic
        has no message with that stamp) and ``found`` flags the matched rows.
        """
        base = self.stamps
        js = self.topics.get(role)
        arr_src: F64 = getattr(js, field_name) if js is not None else np.zeros((0, 0))
        out = np.full((base.size, arr_src.shape[1] if arr_src.ndim == 2 else 0), np.nan)
        found = np.zeros(base.size, dtype=bool)
        if js is None or js.stamp_ns.size == 0 or base.size == 0:
            return out, found
        order = np.argsort(js.stamp_ns, kind='stable')
        st = js.stamp_ns[order]
        pos = np.clip(np.searchsorted(st, base), 0, st.size - 1)
        hit = st[pos] == base
        out[hit] = arr_src[order[pos[hit]]]
        found[hit] = True
        return out, found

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
        wanted = [t for t in names.values() if t in present]
        data = reader.read_topics(wanted)
        counts = dict(reader.counts())
    if names['state'] not in data:
        msg = f'{path}: not a servo_ros loop bag (no {names["state"]} topic)'
        raise BagFormatError(msg)
    topics: dict[str, JointStates] = {}
    times: dict[str, I64] = {}
    for role in _JS:
        td = data.get(names[role])
        if td is not None:
            topics[role] = decode_joint_states(td.data)
            times[role] = td.log_time_ns
    clk = data.get(names['clock'])
    diag = data.get(names['diagnostics'])
    trk = data.get(names['tracking'])
    tracking = None
    if trk is not None and trk.data:
        st = decode_diagnostic_status(trk.data[-1])
        values = st['values']
        assert isinstance(values, dict)
        tracking = {str(k): str(v) for k, v in values.items()}
    return RunRecord(
        bag=path,
        custom_data=dict(meta.custom_data),
        counts=counts,
        topics=topics,
        log_time_ns=times,
        clock_ns=decode_clock(clk.data) if clk is not None else np.zeros(0, np.int64),
        diagnostics=[decode_diagnostic_array(b) for b in diag.data] if diag is not None else [],
        tracking=tracking,
    )
