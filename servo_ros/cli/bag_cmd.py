"""``servo-ros bag info|recover BAG``: describe a bag, or repair one cut short by a crash."""

from __future__ import annotations

import argparse
from typing import Any

import yaml

from servo_ros.bag import BagInfo, RecoverResult, info, recover
from servo_ros.cli.output import fmt, print_json, table
from servo_ros.errors import ConfigError

__all__ = ['add_parser', 'custom_data_rows', 'print_info', 'print_recover', 'run']

_NS = 1e-9


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser('bag', help='inspect or recover a recorded bag')
    bag_sub = p.add_subparsers(dest='bag_command', metavar='ACTION', required=True)
    pi = bag_sub.add_parser('info', help='topics, counts, times and QoS of a bag')
    pi.add_argument('bag', metavar='BAG', help='bag directory')
    pi.add_argument('--json', action='store_true', help='print JSON on stdout')
    pi.set_defaults(func=run)
    pr = bag_sub.add_parser(
        'recover',
        help='rebuild a valid bag from a truncated one (after a crash)',
        description=(
            'Keep every complete record of the MCAP file(s), rewrite a fully indexed file '
            '(the damaged original is kept as <file>.truncated) and rebuild metadata.yaml. '
            'An intact bag is left alone.'
        ),
    )
    pr.add_argument('bag', metavar='BAG', help='bag directory')
    pr.add_argument('--json', action='store_true', help='print JSON on stdout')
    pr.set_defaults(func=run)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``bag info`` or ``bag recover``; errors propagate as ServoError."""
    action = getattr(args, 'bag_command', None)
    if action == 'info':
        bi = info(args.bag)
        if args.json:
            print_json(bi.to_dict())
        else:
            print_info(bi)
        return 0
    if action == 'recover':
        res = recover(args.bag)
        if args.json:
            print_json(res.to_dict())
        else:
            print_recover(res)
        return 0
    msg = f'bag action {action!r} is not one of info, recover'
    raise ConfigError(msg)


def _seconds(ns: int | None) -> str:
    return '-' if ns is None else f'{ns * _NS:.9f}'


def _qos_text(t: object) -> str:
    profiles = getattr(t, 'offered_qos_profiles', ())
    parts = [f'{q.reliability}/{q.durability}/{q.history}:{q.depth}' for q in profiles]
    return ', '.join(parts) if parts else '-'


_OURS = (
    ('servo_ros.scenario', 'scenario'),
    ('servo_ros.mode', 'mode'),
    ('servo_ros.sample_period', 'sample period [s]'),
    ('servo_ros.namespace', 'namespace'),
    ('servo_ros.use_sim_time', 'use_sim_time'),
    ('servo_ros.version', 'recorded by servo_ros'),
)
"""The recorder's custom data keys (servo_ros.nodes.recorder) and their labels in the table."""


def _value_text(v: Any) -> str:
    if isinstance(v, list | tuple):
        return '[' + ', '.join(_value_text(x) for x in v) + ']'
    return fmt(v)


def custom_data_rows(custom: dict[str, str]) -> list[tuple[str, str]]:
    """Readable rows for a bag's custom data (the full text is in ``bag info --json``).

    The recorder's own keys get their labels (``scenario``, ``mode``, ...); the loop
    parameters (YAML in ``servo_ros.loop``) become one row of ``key=value`` items, wrapped by
    the table; other keys show their value, a multi-line one as its first line and its line
    count.
    """
    rows: list[tuple[str, str]] = []
    left = dict(custom)
    for key, label in _OURS:
        if key in left:
            rows.append((label, left.pop(key)))
    loop = left.pop('servo_ros.loop', None)
    if loop is not None:
        try:
            values = yaml.safe_load(loop)
        except yaml.YAMLError:
            values = None
        if isinstance(values, dict):
            items = ', '.join(f'{k}={_value_text(v)}' for k, v in sorted(values.items()))
            rows.append((f'loop parameters ({len(values)})', items or '-'))
        else:
            left['servo_ros.loop'] = loop
    for key, value in sorted(left.items()):
        lines = value.strip().splitlines() or ['']
        text = lines[0] if len(lines) == 1 else f'{lines[0]} ... ({len(lines)} lines, see --json)'
        rows.append((f'custom_data.{key}', text))
    return rows


def print_info(bi: BagInfo) -> None:
    """The ``bag info`` tables."""
    rows: list[tuple[str, object]] = [
        ('path', bi.path),
        ('storage', bi.storage_identifier),
        ('ros_distro', bi.ros_distro),
        ('files', ', '.join(bi.files)),
        ('size [B]', bi.size_bytes),
        ('messages', bi.message_count),
        ('start [s]', _seconds(bi.start_ns)),
        ('end [s]', _seconds(bi.end_ns)),
        ('duration [s]', _seconds(bi.duration_ns)),
        ('chunks', bi.chunk_count),
        ('library', bi.library),
    ]
    rows += custom_data_rows(bi.custom_data)
    table(rows, header=('bag', 'value'), title=f'Bag {bi.path}')
    table(
        [(t.name, t.type, t.message_count, _qos_text(t)) for t in bi.topics],
        header=('topic', 'type', 'messages', 'offered QoS'),
    )
    for w in bi.warnings:
        print(f'warning: {w}')


def print_recover(res: RecoverResult) -> None:
    """The ``bag recover`` tables."""
    if res.rewritten:
        verdict = 'rebuilt from the readable part'
    elif res.metadata_rebuilt:
        verdict = 'storage intact; metadata.yaml rebuilt'
    else:
        verdict = 'intact; nothing changed'
    rows: list[tuple[str, object]] = [
        ('bag', str(res.bag_dir)),
        ('result', verdict),
        ('messages kept', res.message_count),
        ('chunks kept', res.chunks_kept),
        ('bytes dropped', res.dropped_bytes),
        ('original size [B]', res.original_size),
    ]
    rows += [('original moved to', str(p)) for p in res.original_paths]
    rows += [('note', n) for n in res.notes]
    table(rows, header=('recover', 'value'), title=f'Recover {res.bag_dir}')
    table(sorted(res.kept.items()), header=('topic', 'messages kept'))
