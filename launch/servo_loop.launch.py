"""The servo loop as ROS 2 nodes: ``ros2 launch servo_ros servo_loop.launch.py [arg:=value ...]``.

Starts the plant, controller, reference and monitor (and with ``bag:=DIR`` the recorder) with
``config/servo_loop.yaml``, the scenario's file, the launch arguments and your own
``params_file`` (applied last: it wins, as does anything after it in rcl's order).  The plant
starts by itself once every node of the loop reports ready and its endpoints are matched; when
it has run ``duration`` it exits, the launch stops the other nodes (recorder and bridge last,
so the bag and the live view are complete) and ends with status 0.  ``ros2 launch
--show-args`` lists the arguments.

In lockstep every node but the plant runs on sim time (the plant owns ``clock``); ``namespace``
moves the whole loop (its topics and services are relative).  The contract for a controller
of your own (``controller:=false``) is in docs/nodes.md.
"""

from __future__ import annotations

import signal
import tempfile
from pathlib import Path
from typing import Any

from servo_ros.extras import require
from servo_ros.interface import STOPPED_LAST

NODES = ('controller', 'reference', 'monitor', 'plant', 'recorder')
ARGUMENTS = (
    ('scenario', 'large_step', 'scenario file in share/servo_ros/config/scenarios (no .yaml)'),
    ('mode', 'lockstep', 'lockstep (the plant owns clock, sim time) or realtime (wall clock)'),
    (
        'duration',
        '',
        'run length [s] (sim time in lockstep, wall in realtime); empty: the scenario',
    ),
    ('params_file', '', 'your ROS parameter file, applied last (empty: none)'),
    ('bag', '', 'record a rosbag2 MCAP bag into this new directory (empty: no recording)'),
    ('composed', 'false', 'true: every node in one process (servo_ros container)'),
    ('namespace', '', 'ROS namespace of the whole loop, e.g. table1 (empty: the root)'),
    ('log_level', 'info', 'log level of the nodes: debug, info, warn, error or fatal'),
    ('controller', 'true', 'false: leave our controller out and run your own (docs/nodes.md)'),
    ('reference', 'true', 'false: leave the reference node out'),
    ('monitor', 'true', 'false: leave the Lyapunov monitor out'),
    ('foxglove', 'false', 'true: also the bridge node, the loop live in Foxglove (WebSocket)'),
    ('foxglove_port', '8765', 'port of the Foxglove WebSocket server (127.0.0.1)'),
)
_BOOL = {'true': True, 'false': False, '1': True, '0': False, 'yes': True, 'no': False}


def _bool(context: Any, name: str) -> bool:
    from launch.substitutions import LaunchConfiguration

    raw = LaunchConfiguration(name).perform(context).strip().lower()
    if raw not in _BOOL:
        msg = f'launch argument {name}:={raw!r} must be true or false'
        raise ValueError(msg)
    return _BOOL[raw]


def _loop(context: Any) -> list[Any]:
    """The loop's actions, built from the resolved launch arguments."""
    import yaml
    from ament_index_python.packages import get_package_share_directory
    from launch.actions import EmitEvent, LogInfo, RegisterEventHandler
    from launch.event_handlers import OnProcessExit, OnShutdown
    from launch.events.process import SignalProcess
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    def arg(name: str) -> str:
        return str(LaunchConfiguration(name).perform(context)).strip()

    share = Path(get_package_share_directory('servo_ros')) / 'config'
    scenario, mode = arg('scenario'), arg('mode')
    scenario_file = share / 'scenarios' / f'{scenario}.yaml'
    if not scenario_file.is_file():
        known = ', '.join(sorted(p.stem for p in scenario_file.parent.glob('*.yaml')))
        msg = f'launch argument scenario:={scenario!r} is not a scenario (known: {known})'
        raise ValueError(msg)
    if mode not in ('lockstep', 'realtime'):
        msg = f"launch argument mode:={mode!r} must be 'lockstep' or 'realtime'"
        raise ValueError(msg)
    overrides: dict[str, Any] = {'mode': mode}
    if arg('duration'):
        try:
            overrides['duration'] = float(arg('duration'))
        except ValueError:
            msg = f'launch argument duration:={arg("duration")!r} must be a number of seconds'
            raise ValueError(msg) from None
    user = arg('params_file')
    if user and not Path(user).expanduser().is_file():
        msg = f'launch argument params_file:={user!r}: no such file'
        raise ValueError(msg)
    level = arg('log_level').lower()
    if level not in ('debug', 'info', 'warn', 'error', 'fatal'):
        msg = f'launch argument log_level:={level!r} must be debug, info, warn, error or fatal'
        raise ValueError(msg)
    lockstep = mode == 'lockstep'
    bag = arg('bag')
    names = [n for n in NODES[:3] if _bool(context, n)] + ['plant']
    if bag:
        overrides['bag_path'] = str(Path(bag).expanduser().resolve())
        names.append('recorder')
    if _bool(context, 'foxglove'):
        if _bool(context, 'composed'):
            msg = 'launch argument foxglove:=true: not with composed:=true (its own process)'
            raise ValueError(msg)
        require('foxglove', 'launch argument foxglove:=true')  # before any node starts
        try:
            overrides['foxglove_port'] = int(arg('foxglove_port'))
        except ValueError:
            msg = f'launch argument foxglove_port:={arg("foxglove_port")!r} must be a port'
            raise ValueError(msg) from None
        names.append('bridge')
    namespace = arg('namespace').strip('/')
    files = [str(share / 'servo_loop.yaml'), str(scenario_file)]
    env = {'SERVO_ROS_NODES': ','.join(names), 'PYTHONUNBUFFERED': '1'}

    # the launch arguments as a /** file of their own: a dict would become a node section
    # (launch_ros names the node), which beats /** in the user's file whatever the order
    with tempfile.NamedTemporaryFile(
        'w', prefix='servo_ros_launch_', suffix='.yaml', delete=False
    ) as fh:
        yaml.safe_dump({'/**': {'ros__parameters': overrides}}, fh)
    files.append(fh.name)

    def params(sim_time: bool) -> list[Any]:
        out: list[Any] = [*files, {'use_sim_time': sim_time}]
        return out + ([str(Path(user).expanduser())] if user else [])

    prefix = namespace.replace('/', '.') + '.' if namespace else ''

    def ros_args(*loggers: str) -> list[str]:  # our nodes' loggers, not rcl's or rmw's
        return [a for n in loggers for a in ('--log-level', f'{prefix}{n}:={level}')]

    if _bool(context, 'composed'):
        procs = [
            Node(
                package='servo_ros',
                executable='container',
                namespace=namespace,
                output='screen',
                arguments=['--nodes', ','.join(names), *(['--sim-time'] if lockstep else [])],
                parameters=params(False),
                ros_arguments=ros_args(*names),
                additional_env=env,
            )
        ]
        ends_run, first, last = procs[0], procs, []
    else:
        by_name = {
            n: Node(
                package='servo_ros',
                executable=n,
                name=n,
                namespace=namespace,
                output='screen',
                parameters=params(lockstep and n != 'plant'),
                ros_arguments=ros_args(n),
                additional_env=env,
            )
            for n in names
        }
        procs = list(by_name.values())
        ends_run = by_name['plant']
        first = [p for n, p in by_name.items() if n != 'plant' and n not in STOPPED_LAST]
        last = [p for n, p in by_name.items() if n in STOPPED_LAST]

    def sigint(actions: list[Any]) -> list[Any]:
        return [
            EmitEvent(
                event=SignalProcess(
                    signal_number=signal.SIGINT, process_matcher=lambda p, a=a: p is a
                )
            )
            for a in actions
        ]

    exited: set[int] = set()

    def on_exit(event: Any, context: Any) -> list[Any]:
        """A process ended: a failure ends the launch; the plant's end ends the run."""
        exited.add(id(event.action))
        if context.is_shutdown:  # Ctrl-C or a failure: launch stops every process itself
            return []
        if event.returncode != 0:  # an exception ends the launch with a non-zero status
            msg = f'{event.action.name} exited with status {event.returncode}: run failed'
            raise RuntimeError(msg)
        out: list[Any] = []
        if event.action is ends_run:  # the run is over: the readers last
            out += [LogInfo(msg='servo_ros: run over, stopping the loop')]
            out += sigint([a for a in first if id(a) not in exited])
            if not first or all(id(a) in exited for a in first):
                out += sigint(last)
        elif id(ends_run) in exited and all(id(a) in exited for a in first):
            out += sigint([a for a in last if id(a) not in exited])
        return out

    handlers = [
        RegisterEventHandler(OnProcessExit(target_action=p, on_exit=on_exit)) for p in procs
    ]
    handlers.append(  # the launch arguments' file goes with the launch
        RegisterEventHandler(
            OnShutdown(on_shutdown=lambda *_: Path(fh.name).unlink(missing_ok=True))
        )
    )
    return [*procs, *handlers]


def generate_launch_description() -> Any:
    """The launch description (needs ``launch``, ``launch_ros`` and the ament index)."""
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    from launch import LaunchDescription

    args = [DeclareLaunchArgument(n, default_value=d, description=t) for n, d, t in ARGUMENTS]
    return LaunchDescription([*args, OpaqueFunction(function=_loop)])
