"""``servo-ros bag info|recover BAG``: describe a bag, or repair one cut short by a crash."""

from __future__ import annotations

import argparse

from servo_ros.bag import BagInfo, RecoverResult, info, recover
from servo_ros.cli.output import print_json, table
from servo_ros.errors import ConfigError

__all__ = ['add_parser', 'print_info', 'print_recover', 'run']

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
    rows += [(f'custom_data.{k}', v) for k, v in sorted(bi.custom_data.items())]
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
