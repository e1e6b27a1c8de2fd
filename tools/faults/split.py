"""The loop split across two network namespaces: plant in A; controller, reference, monitor
and recorder in B (see :mod:`tools.faults.netns`).

The launcher (:class:`~servo_ros.ros.launcher.LoopRun`) must itself run in B: its probe
node reads every node's ``/diagnostics`` and calls ``/plant/start``.  So a run is a *driver*
process, ``nsenter --net=<B> python -m tools.faults.split SPEC OUT``, which starts the
nodes with :class:`SplitLoopRun` (the plant forked inside namespace A), executes a *plan*
(what to do while the loop runs: nothing, cut the link, change the emulated delay ...) and
writes what it observed to ``OUT`` (JSON).  :func:`run_split` does all of that from a test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from tools.faults.netns import NetnsLink, enter_netns

__all__ = ['PLANS', 'SplitLoopRun', 'main', 'run_split']

MODULE = 'tools.faults.split'


class SplitLoopRun(LoopRun):
    """A LoopRun whose plant process starts in namespace A, every other one in B.

    Parameters
    ----------
    opts : RunOptions
        What to run.
    link : NetnsLink
        The namespaces (this process must already be in B).
    profiles : mapping
        Fast DDS profile of each side (``'a'``, ``'b'``).
    on_status : callable, optional
        As for LoopRun.
    """

    def __init__(
        self,
        opts: RunOptions,
        link: NetnsLink,
        profiles: Mapping[str, Path],
        *,
        on_status: Callable[[str, Any], None] | None = None,
    ) -> None:
        super().__init__(opts, on_status=on_status)
        self.link = link
        self.profiles = dict(profiles)
        self._spawning = ''

    def env(self) -> dict[str, str]:
        """The launcher's environment, with the DDS settings of the process's side."""
        env = super().env()
        side = 'a' if self._spawning == 'plant' else 'b'
        env.update(self.link.ros_env(self.profiles[side]))
        return env

    def spawn(self, name: str) -> subprocess.Popen[bytes]:
        """Start a node; the plant is forked while this thread is in namespace A."""
        self._spawning = name
        try:
            if name == 'plant':
                with enter_netns(self.link.path('a')):
                    return super().spawn(name)
            return super().spawn(name)
        finally:
            self._spawning = ''


# -- plans: what the driver does while the loop runs ----------------------------------------
class Observer:
    """Everything the driver saw: status changes, plan events, the plant's step count."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.statuses: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self._last: dict[str, tuple[int, str]] = {}

    def on_status(self, node: str, st: Any) -> None:
        key = (int(st.level), str(st.message))
        if self._last.get(node) == key and node != 'plant':
            return
        self._last[node] = key
        vals = {k: st.values[k] for k in ('steps', 't', 'finished', 'u_c') if k in st.values}
        self.statuses.append(
            {
                't': time.monotonic() - self.t0,
                'node': node,
                'level': int(st.level),
                'message': str(st.message),
                'values': vals,
            }
        )

    def event(self, what: str, **data: Any) -> None:
        self.events.append({'t': time.monotonic() - self.t0, 'event': what, **data})


def _namespaces(lr: Any, link: NetnsLink) -> dict[str, str]:
    """Which namespace (``'a'``, ``'b'`` or ``'?'``) each node process runs in."""
    ino = {link.path(s).stat().st_ino: s for s in ('a', 'b')}
    out = {}
    for name, p in lr.procs.items():
        try:
            out[name] = ino.get(os.stat(f'/proc/{p.pid}/ns/net').st_ino, '?')
        except OSError:
            out[name] = 'gone'
    return out


def _steps(lr: Any) -> int:
    st = lr.status.get('plant')
    try:
        return int(st.values.get('steps', 0)) if st is not None else 0
    except ValueError:
        return 0


def _wait(lr: Any, cond: Callable[[], bool], timeout: float, what: str) -> None:
    t_end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t_end:
            msg = f'timed out after {timeout:g} s waiting for {what}'
            raise TimeoutError(msg)
        lr.spin(0.02)


def plan_clean(lr: Any, link: NetnsLink, obs: Observer, args: Mapping[str, Any]) -> None:
    """Run to the end, touching nothing."""
    del link, obs, args
    lr.wait_done(600.0)


def plan_link_cut(lr: Any, link: NetnsLink, obs: Observer, args: Mapping[str, Any]) -> None:
    """``ip link set <A's interface> down`` at ``at_steps`` for ``cut_s`` [s], then up."""
    _wait(lr, lambda: _steps(lr) >= int(args['at_steps']), 120.0, 'the cut step')
    obs.event('link_down', steps=_steps(lr))
    link.set_link(False)
    lr.spin(float(args['cut_s']))
    link.set_link(True)
    obs.event('link_up', steps=_steps(lr))
    lr.wait_done(600.0)


def plan_netem_cut(lr: Any, link: NetnsLink, obs: Observer, args: Mapping[str, Any]) -> None:
    """Emulated link cut (netem ``cut``: every frame dropped) at ``after_s`` for ``cut_s``."""
    from tools.faults.netem import control

    del link
    sock = str(args['control'])
    lr.spin(float(args['after_s']))
    obs.event('cut', stats=control(sock, cut=True), steps=_steps(lr))
    lr.spin(float(args['cut_s']))
    obs.event('restore', stats=control(sock, cut=False), steps=_steps(lr))
    lr.wait_done(600.0)


PLANS: dict[str, Callable[[Any, NetnsLink, Observer, Mapping[str, Any]], None]] = {
    'clean': plan_clean,
    'link_cut': plan_link_cut,
    'netem_cut': plan_netem_cut,
}


# -- driver ---------------------------------------------------------------------------------
def _options(d: Mapping[str, Any]) -> RunOptions:
    return RunOptions(
        scenario=str(d.get('scenario', 'large_step')),
        duration=d.get('duration'),
        realtime=bool(d.get('realtime', False)),
        bag=Path(d['bag']) if d.get('bag') else None,
        extra_files=tuple(Path(p) for p in d.get('extra_files', ())),
        run_dir=Path(d['run_dir']),
        nodes=tuple(d.get('nodes', ('controller', 'reference', 'monitor', 'plant'))),
        startup_timeout=float(d.get('startup_timeout', 90.0)),
        rt_priority=d.get('rt_priority'),
    )


def drive(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Run one split loop as described by ``spec`` (inside namespace B); the observations."""
    from servo_ros.ros.summary import run_summary

    link = NetnsLink.from_dict(spec['link'])
    profiles = {k: Path(v) for k, v in spec['profiles'].items()}
    os.environ.update(link.ros_env(profiles['b']))  # the probe node lives in B too
    obs = Observer()
    opts = _options(spec['opts'])
    plan = PLANS[str(spec.get('plan', 'clean'))]
    out: dict[str, Any] = {'run_dir': str(opts.run_dir), 'error': ''}
    lr = SplitLoopRun(opts, link, profiles, on_status=obs.on_status)
    try:
        with lr:
            obs.event('started', domain_id=lr.domain_id)
            lr.wait_ready()
            obs.event('ready', netns=_namespaces(lr, link))
            plan(lr, link, obs, spec.get('plan_args', {}))
            obs.event('done', steps=_steps(lr))
        out['summary'] = run_summary(lr)
    except Exception as exc:  # reported to the test, which asserts on it
        out['error'] = f'{type(exc).__name__}: {exc}'
    out['statuses'] = obs.statuses
    out['events'] = obs.events
    out['node_summaries'] = lr.summaries()
    out['exit_codes'] = {k: v for k, v in lr.exit_codes.items()}
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m tools.faults.split SPEC.json OUT.json``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print('usage: python -m tools.faults.split SPEC.json OUT.json', file=sys.stderr)
        return 2
    spec = json.loads(Path(args[0]).read_text())
    out = drive(spec)
    tmp = Path(args[1] + '.tmp')
    tmp.write_text(json.dumps(out, indent=1, default=str, allow_nan=True))
    tmp.replace(args[1])
    return 0


def run_split(
    link: NetnsLink,
    work: Path,
    opts: Mapping[str, Any],
    *,
    plan: str = 'clean',
    plan_args: Mapping[str, Any] | None = None,
    timeout: float = 300.0,
) -> dict[str, Any]:
    """Run the split loop from the test process (any namespace); the driver's observations.

    ``opts`` are :class:`~servo_ros.ros.run_options.RunOptions` fields as JSON values
    (``run_dir`` defaults to ``work/run``).
    """
    work.mkdir(parents=True, exist_ok=True)
    profiles = link.write_profiles(work)
    spec = {
        'link': link.to_dict(),
        'profiles': {k: str(v) for k, v in profiles.items()},
        'opts': {'run_dir': str(work / 'run'), **opts},
        'plan': plan,
        'plan_args': dict(plan_args or {}),
    }
    spec_path, out_path = work / 'spec.json', work / 'out.json'
    spec_path.write_text(json.dumps(spec, indent=1))
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)
    env.pop('SERVO_ROS_RUN_DIR', None)
    with (work / 'driver.log').open('wb') as log:
        p = subprocess.run(
            [*link.nsenter('b'), sys.executable, '-m', MODULE, str(spec_path), str(out_path)],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            timeout=timeout,
            check=False,
        )
    if p.returncode != 0 or not out_path.is_file():
        tail = (work / 'driver.log').read_text(errors='replace').strip().splitlines()[-5:]
        msg = f'split driver failed (exit {p.returncode}): {" | ".join(tail)}'
        raise RuntimeError(msg)
    out: dict[str, Any] = json.loads(out_path.read_text())
    return out


if __name__ == '__main__':
    raise SystemExit(main())
