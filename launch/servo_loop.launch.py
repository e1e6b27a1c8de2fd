"""ROS 2 launch file of the servo loop (for full ROS installs; ``servo-ros run`` needs none).

``ros2 launch servo_ros servo_loop.launch.py [scenario:=large_step] [mode:=lockstep]``

Starts the plant, controller, monitor and reference (and, with ``bag:=DIR``, the recorder)
with ``config/servo_loop.yaml`` and ``config/scenarios/<scenario>.yaml``.  In lockstep
every node but the plant (which owns ``/clock``) runs on sim time.  The plant starts by
itself once the loop is up and matched (``SERVO_ROS_START=auto``); the monitor then needs
its ~2 s for c* before it subscribes, so start it first or give ``start_delay:=3``.

The imports live inside :func:`generate_launch_description`, so this file can be imported
(and linted) where the ``launch`` packages are not installed.
"""

from __future__ import annotations

from typing import Any

NODES = ('controller', 'reference', 'monitor', 'plant')


def generate_launch_description() -> Any:
    """The launch description (requires ``launch``, ``launch_ros`` and the ament index)."""
    try:
        from launch.actions import DeclareLaunchArgument, TimerAction
        from launch.conditions import IfCondition
        from launch.substitutions import (
            LaunchConfiguration,
            PathJoinSubstitution,
            PythonExpression,
        )
        from launch_ros.actions import Node
        from launch_ros.substitutions import FindPackageShare

        from launch import LaunchDescription
    except ImportError as exc:  # pragma: no cover - only on a ROS install
        msg = f'servo_loop.launch.py needs a full ROS 2 install with launch_ros ({exc})'
        raise RuntimeError(msg) from exc

    scenario = LaunchConfiguration('scenario')
    mode = LaunchConfiguration('mode')
    bag = LaunchConfiguration('bag')
    share = FindPackageShare('servo_ros')
    files = [
        PathJoinSubstitution([share, 'config', 'servo_loop.yaml']),
        PathJoinSubstitution([share, 'config', 'scenarios', [scenario, '.yaml']]),
    ]
    lockstep = PythonExpression(["'", mode, "' == 'lockstep'"])
    env = {'SERVO_ROS_START': 'auto'}

    def node(name: str, extra: dict[str, Any] | None = None, **kw: Any) -> Any:
        params: list[Any] = [*files, {'mode': mode}]
        if name != 'plant':
            params.append({'use_sim_time': lockstep})
        if extra:
            params.append(extra)
        return Node(
            package='servo_ros',
            executable=name,
            name=name,
            output='screen',
            parameters=params,
            additional_env=env,
            **kw,
        )

    actions: list[Any] = [
        DeclareLaunchArgument(
            'scenario',
            default_value='large_step',
            description='scenario in share/servo_ros/config/scenarios',
        ),
        DeclareLaunchArgument(
            'mode',
            default_value='lockstep',
            description='lockstep (plant owns /clock) or realtime',
        ),
        DeclareLaunchArgument(
            'bag', default_value='', description='record a bag into this directory (empty: no)'
        ),
        DeclareLaunchArgument(
            'start_delay',
            default_value='3.0',
            description='seconds before the plant starts (monitor c*)',
        ),
    ]
    actions += [node(n) for n in NODES if n != 'plant']
    actions.append(
        node(
            'recorder',
            {'bag_path': bag},
            condition=IfCondition(PythonExpression(["'", bag, "' != ''"])),
        )
    )
    actions.append(TimerAction(period=LaunchConfiguration('start_delay'), actions=[node('plant')]))
    return LaunchDescription(actions)
