"""``servo-ros run``: the loop as ROS 2 nodes (lockstep or real time), live, then a summary.

Each node runs as its own process (``--composed``: all in one container process) in an
isolated ROS domain with localhost discovery.  The summary has the keys of ``simulate``
(``converged``, ``settle_time_s``, ``final_theta_rad``, ``steps``) with the same meaning,
plus ``steps_per_s``, ``real_time_factor``, ``max_V``, ``alarms`` and the node health; in
lockstep it also compares the trajectory with ``simulate`` sample by sample.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from servo_ros.cli.common import add_config_args, add_foxglove_arg, existing_dir, float_in, int_in
from servo_ros.cli.output import print_json, table
from servo_ros.core.simulate import ARCSEC
from servo_ros.errors import ConfigError, TransportError
from servo_ros.extras import require
from servo_ros.ros.summary import as_float, run_summary

__all__ = ['add_parser', 'run', 'run_summary']


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser('run', help='run the loop as ROS 2 nodes (lockstep or real time)')
    add_config_args(p, default_scenario='large_step')
    p.add_argument(
        '--duration',
        type=float_in(0.0, 1e6, lo_open=True),
        metavar='S',
        help='run length [s]: simulated in lockstep, wall in real time',
    )
    p.add_argument('--realtime', action='store_true', help='wall-clock pacing at 1/h')
    p.add_argument(
        '--composed',
        action='store_true',
        help='all nodes in one process on one executor (component container)',
    )
    p.add_argument(
        '--bag', type=existing_dir, metavar='DIR', help='record a bag (recorder node) in DIR'
    )
    p.add_argument(
        '--overwrite', action='store_true', help='with --bag: replace an existing bag in DIR'
    )
    p.add_argument(
        '--run-dir',
        type=existing_dir,
        metavar='DIR',
        help='keep the parameter file, node logs and summaries here',
    )
    p.add_argument(
        '--domain-id',
        type=int_in(0, 232),
        metavar='N',
        help='pin the ROS domain id, 0..232 (default: one no other DDS participant here uses)',
    )
    p.add_argument(
        '--rt-priority',
        type=int_in(1, 99),
        metavar='N',
        help='real time: SCHED_FIFO priority N (1..99) for plant, controller and reference',
    )
    p.add_argument(
        '--external',
        type=external_nodes,
        action='append',
        default=[],
        metavar='NODE',
        help='leave our NODE out (controller, reference, monitor; repeatable or a comma '
        'list) and wait for your own in its place (the contract: docs/nodes.md)',
    )
    add_foxglove_arg(p, serves='also serve the loop live to Foxglove (the bridge node)')
    p.add_argument('--quiet', action='store_true', help='no live progress lines')
    p.set_defaults(func=run)


EXTERNAL = ('controller', 'reference', 'monitor')
"""The nodes ``--external`` may leave out (the plant is the bench itself)."""


def external_nodes(text: str) -> tuple[str, ...]:
    """An argparse ``type``: a comma list of :data:`EXTERNAL` node names."""
    names = tuple(n.strip() for n in text.split(','))
    bad = [n for n in names if n not in EXTERNAL]
    if bad:
        msg = f'{bad[0]!r} is not a node you can replace (one of: {", ".join(EXTERNAL)})'
        raise argparse.ArgumentTypeError(msg)
    return names


def _print_summary(out: dict[str, Any]) -> None:
    rows: list[tuple[str, object]] = []
    for k in (
        'scenario',
        'mode',
        'composed',
        'converged',
        'settle_time_s',
        'final_theta_rad',
        'final_error_arcsec',
        'steps',
        'steps_per_s',
        'real_time_factor',
        'max_V',
        'c_star',
        'matches_simulate',
        'simulate_max_abs_diff_rad',
    ):
        if k in out:
            rows.append((k, out[k]))
    for k, v in (out.get('realtime') or {}).items():
        rows.append((f'realtime.{k}', v))
    table(rows, header=('run', 'value'), title=f'servo-ros run: {out["scenario"]}')
    table(
        [
            (n, s['level'], s['worst_level'], s['exit_code'], s['message'])
            for n, s in out['nodes'].items()
        ],
        header=('node', 'level', 'worst', 'exit', 'message'),
        title='Node health',
    )
    for title, items in (('Alarms', out['alarms']), ('Warnings', out['warnings'])):
        print(f'{title}: ' + ('none' if not items else ''))
        for a in items:
            print(f'  - {a}')


def run(args: argparse.Namespace) -> int:
    """Run the loop; returns the exit status (0: the run completed)."""

    keep = args.run_dir is not None
    if args.rt_priority is not None and not args.realtime:
        msg = '--rt-priority applies to real-time runs only: add --realtime'
        raise ConfigError(msg)
    if args.overwrite and args.bag is None:
        msg = '--overwrite replaces the bag of --bag DIR: give --bag'
        raise ConfigError(msg)
    if args.foxglove is not None:
        require('foxglove', '--foxglove')  # the bridge node's SDK, before any node starts
    extra = [Path(f) for f in args.params_file]
    if args.bag is not None and args.bag.is_dir() and any(args.bag.iterdir()):
        if not args.overwrite:
            msg = (
                f'--bag {args.bag}: the directory exists and is not empty; pass --overwrite '
                'to replace the bag in it, or choose a new directory'
            )
            raise ConfigError(msg)
        if not (args.bag / 'metadata.yaml').is_file() and not any(args.bag.glob('*.mcap')):
            msg = f'--bag {args.bag}: not a bag (no metadata.yaml, no .mcap); not replaced'
            raise ConfigError(msg)
    with tempfile.TemporaryDirectory(prefix='servo_ros_args_') as tmp:
        if args.overwrite:
            ow = Path(tmp) / 'overwrite.yaml'
            ow.write_text('/**:\n  ros__parameters:\n    overwrite: true\n')
            extra.append(ow)
        return _run(args, tuple(extra), keep)


def _run(args: argparse.Namespace, extra: tuple[Path, ...], keep: bool) -> int:
    from servo_ros.ros.launcher import LoopRun, NodeStatus
    from servo_ros.ros.run_options import LOOP_NODES, RunOptions
    from servo_ros.ros.spinning import StopFlag, dump_stacks_on_signal

    dump_stacks_on_signal()  # kill -USR1: where a run that seems stuck is waiting
    external = {n for group in args.external for n in group}
    opts = RunOptions(
        scenario=args.scenario,
        duration=args.duration,
        realtime=args.realtime,
        composed=args.composed,
        bag=args.bag,
        extra_files=extra,
        run_dir=args.run_dir,
        domain_id=args.domain_id,
        rt_priority=args.rt_priority,
        nodes=tuple(n for n in LOOP_NODES if n not in external),
        foxglove=args.foxglove,
    )
    live = sys.stderr if args.json else sys.stdout
    last = [0.0]
    holder: dict[str, Any] = {'final': False}

    def progress(node: str, st: NodeStatus) -> None:
        if node == 'bridge' and 'port' in st.values and not holder.get('foxglove'):
            holder['foxglove'] = st.values['port']
            print(
                f'servo-ros run: Foxglove: ws://127.0.0.1:{st.values["port"]}',
                file=live,
                flush=True,
            )
        if args.quiet or node != 'plant' or st.values.get('steps') in (None, '0'):
            return
        if holder['final']:
            return  # the final line is printed once
        now = time.monotonic()
        final = st.values.get('finished') == 'true'
        if now - last[0] < 0.4 and not final:
            return
        last[0] = now
        holder['final'] = final
        v = st.values
        mon = holder['lr'].status.get('monitor')
        extra = ''
        if mon is not None and 'V' in mon.values:
            # the monitor lags the plant (up to the flow window): its V is labelled with the
            # time of its own last sample, not shown as if it were the plant's
            inside = 'inside' if mon.values.get('inside') in ('1', '1.0') else 'outside'
            n_mon = as_float(mon.values.get('count.samples'))
            h = holder['lr'].scenario.loop.sample_period
            if n_mon >= 1 and holder['lr'].lockstep:  # sample k is at k h
                at = f'({(n_mon - 1) * h:.3f} s)'
            else:
                at = f'(sample {int(n_mon)})' if n_mon >= 1 else ''
            extra = f'  V{at} = {as_float(mon.values["V"]):.3g} ({inside} c*)'
        print(
            f'  t = {as_float(v.get("t")):7.3f} s'
            f'  theta = {as_float(v.get("theta")) / ARCSEC:+12.4f} arcsec'
            f'  steps/s = {as_float(v.get("steps_per_s")):7.0f}{extra}',
            file=live,
            flush=True,
        )

    stop = StopFlag()  # Ctrl-C and SIGTERM: the launcher stops at its next spin
    restore = stop.install()
    lr = LoopRun(opts, on_status=progress, stop=stop)
    holder['lr'] = lr
    ok = False
    try:
        with lr:
            mode = 'lockstep' if lr.lockstep else 'real time'
            how = 'composed' if opts.composed else 'one process per node'
            print(
                f'servo-ros run: {lr.scenario.name}, {mode}, {how}, {lr.scenario.duration:g} s, '
                f'ROS_DOMAIN_ID={lr.domain_id} ({lr.domain_reason})',
                file=live,
                flush=True,
            )
            if external:
                print(
                    f'servo-ros run: waiting up to {opts.startup_timeout:g} s for your own '
                    f'{", ".join(sorted(external))} in ROS_DOMAIN_ID={lr.domain_id}, namespace '
                    f'{opts.namespace} (node name as ours; the contract: docs/nodes.md)',
                    file=live,
                    flush=True,
                )
            try:
                lr.wait_ready()
            except TransportError as exc:
                if not external:
                    raise
                mine = ', '.join(sorted(external))
                msg = f'{exc} (waiting for the external {mine}: is yours running?)'
                raise TransportError(msg) from None
            lr.wait_done()
        out = run_summary(lr)
        ok = True
    finally:
        restore()
        if not keep and (ok or not lr.procs):  # nothing ran: nothing to look at
            shutil.rmtree(lr.run_dir, ignore_errors=True)
        else:
            print(f'servo-ros run: logs and summaries in {lr.run_dir}', file=sys.stderr)
    if args.json:
        print_json(out)
    else:
        _print_summary(out)
    return 0
