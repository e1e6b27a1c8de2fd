"""The real ROS 2 tools (``../shared/ros2-tools``): a colcon workspace and ``ros2`` commands.

Issue 9: the package is built and started as a ROS user does it.  The session fixture
:func:`ros2_tools` builds the tools once into a stable cache directory
(``$XDG_CACHE_HOME/servo_ros/ros2-tools``, else ``~/.cache/servo_ros/ros2-tools``; the
install script is idempotent) and pip-installs the project's run-time requirements (the
``install_requires`` of ``setup.py``, and the Foxglove SDK of its ``foxglove`` extra) into
its venv; :func:`ros2_workspace` copies the
package into a temporary colcon workspace and runs ``colcon build`` there.  Each test gets
a :class:`Ros2` (fixture :func:`ros2`): the environment of ``source DIR/setup.bash && source
ws/install/setup.bash``, a ROS domain of its own (the project's allocator,
:func:`servo_ros.ros.domain.allocate_domain`), localhost discovery, and helpers to run
``ros2 ...`` with a timeout and to start and stop a loop in its own process group.

Where ``../shared/ros2-tools`` is absent (a clone outside this machine) every test here is
skipped with a one-line reason; where it is present but the tools or the workspace do not
build, the tests fail (an error at set-up, with the end of the build log).
"""

from __future__ import annotations

import ast
import contextlib
import fcntl
import hashlib
import os
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from .helpers import Ros2, open_ros2, tail

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / 'shared' / 'ros2-tools'
SOURCES = ('setup.py', 'setup.cfg', 'package.xml', 'resource', 'servo_ros', 'config', 'launch')
"""What of the project goes into the workspace (what a ROS user's ``src/servo_ros`` holds)."""
INSTALL_TIMEOUT = 1200.0
BUILD_TIMEOUT = 600.0
# what the sourced scripts set, plus the guard of the ROS wheels' re-exec bootstrap (set by
# the project venv's rclpy: inherited, it would keep the tools' python from setting its
# LD_LIBRARY_PATH)
_DROP_VARS = re.compile(
    r'^(VIRTUAL_ENV|PYTHONPATH|PYTHONHOME|AMENT_.*|CMAKE_PREFIX_PATH|COLCON_.*|ROS_.*|RMW_.*'
    r'|FASTRTPS_.*|FASTDDS_.*|CYCLONEDDS_.*|SERVO_ROS_.*|LD_LIBRARY_PATH|PYTEST_.*'
    r'|_ROS_WHEELS_BOOTSTRAP_COMPLETE)$'
)


def tools_dir() -> Path:
    """Where the tools are built and kept across runs."""
    base = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    return Path(base) / 'servo_ros' / 'ros2-tools'


USER_EXTRAS = ('foxglove',)
"""Extras a ROS user adds for the features tested here (``foxglove:=true``: the SDK)."""


def _setup_keyword(name: str) -> object:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == name:
            return ast.literal_eval(node.value)
    msg = f'setup.py has no literal {name}'
    raise AssertionError(msg)


def requirements() -> list[str]:
    """The ``install_requires`` of ``setup.py`` and its :data:`USER_EXTRAS` (read, not run)."""
    extras = _setup_keyword('extras_require')
    assert isinstance(extras, dict)
    base = _setup_keyword('install_requires')
    assert isinstance(base, list)
    return [str(v) for v in base] + [str(v) for e in USER_EXTRAS for v in extras[e]]


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock: concurrent test sessions build the shared directory one at a time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w') as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def clean_env() -> dict[str, str]:
    """This process's environment without the project venv and any ROS/DDS settings."""
    venv_bin = str(Path(sys.prefix) / 'bin')
    env = {k: v for k, v in os.environ.items() if not _DROP_VARS.match(k)}
    env['PATH'] = os.pathsep.join(
        p for p in env.get('PATH', '/usr/bin:/bin').split(os.pathsep) if p and p != venv_bin
    )
    return env


def sourced_env(scripts: Sequence[Path], base: dict[str, str]) -> dict[str, str]:
    """The environment after ``source``-ing ``scripts`` in bash, as a user's shell has it."""
    cmd = ' && '.join(f'source {shlex.quote(str(s))}' for s in scripts) + ' && env -0'
    out = subprocess.run(
        ['bash', '-c', cmd], env=base, capture_output=True, timeout=60, check=True
    ).stdout
    return dict(kv.split('=', 1) for kv in out.decode().split('\0') if '=' in kv)


def _fail(what: str, proc: subprocess.CompletedProcess[str]) -> None:
    text = tail((proc.stdout or '') + (proc.stderr or ''))
    pytest.fail(f'{what} failed (exit {proc.returncode}):\n{text}', pytrace=False)


# -- session: tools and workspace -------------------------------------------------------------
@pytest.fixture(scope='session')
def ros2_tools() -> Path:
    """The built tools directory (``DIR/setup.bash``), with the project's requirements."""
    script = SHARED / 'install'
    if not script.is_file():
        pytest.skip(f'the real ROS 2 tools are not here ({SHARED} is absent)')
    d = tools_dir()
    base = clean_env()
    with _locked(d.parent / (d.name + '.lock')):
        try:
            p = subprocess.run(
                ['bash', str(script), str(d)],
                env=base,
                capture_output=True,
                text=True,
                timeout=INSTALL_TIMEOUT,
            )
        except subprocess.TimeoutExpired:
            pytest.fail(f'{script} {d} did not finish in {INSTALL_TIMEOUT:g} s', pytrace=False)
        if p.returncode != 0:
            _fail(f'{script} {d}', p)
        reqs = requirements()
        stamp = d / '.servo_ros-requirements'
        digest = hashlib.sha256('\n'.join(reqs).encode()).hexdigest()
        if not stamp.is_file() or stamp.read_text() != digest:
            pip = [str(d / 'venv' / 'bin' / 'python'), '-m', 'pip', 'install', '-q']
            p = subprocess.run(
                [*pip, '--disable-pip-version-check', *reqs],
                env=base,
                capture_output=True,
                text=True,
                timeout=INSTALL_TIMEOUT,
            )
            if p.returncode != 0:
                _fail(f'pip install of {reqs} into {d}/venv', p)
            stamp.write_text(digest)
    return d


@pytest.fixture(scope='session')
def ros2_workspace(ros2_tools: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A colcon workspace with the package copied into ``src/servo_ros`` and built."""
    ws = tmp_path_factory.mktemp('ros2_ws')
    src = ws / 'src' / 'servo_ros'
    src.mkdir(parents=True)
    skip = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=skip)
        else:
            shutil.copy2(p, src / name)
    env = sourced_env([ros2_tools / 'setup.bash'], clean_env())
    colcon = shutil.which('colcon', path=env['PATH'])
    assert colcon is not None and colcon.startswith(str(ros2_tools)), colcon
    try:
        p = subprocess.run(
            [colcon, 'build', '--event-handlers', 'console_direct-'],
            cwd=ws,
            env=env,
            capture_output=True,
            text=True,
            timeout=BUILD_TIMEOUT,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f'colcon build in {ws} did not finish in {BUILD_TIMEOUT:g} s', pytrace=False)
    if p.returncode != 0:
        _fail(f'colcon build in {ws}', p)
    return ws


@pytest.fixture(scope='session')
def ros2_base_env(ros2_tools: Path, ros2_workspace: Path) -> dict[str, str]:
    """``source DIR/setup.bash && source ws/install/setup.bash`` (no domain yet)."""
    scripts = [ros2_tools / 'setup.bash', ros2_workspace / 'install' / 'setup.bash']
    return sourced_env(scripts, clean_env())


@pytest.fixture
def ros2(ros2_base_env: dict[str, str], ros2_workspace: Path, tmp_path: Path) -> Iterator[Ros2]:
    """A :class:`Ros2` of its own for one test (see :func:`open_ros2`)."""
    with open_ros2(ros2_base_env, ros2_workspace, tmp_path) as ros:
        yield ros


@pytest.fixture(scope='module')
def ros2_module(
    ros2_base_env: dict[str, str], ros2_workspace: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Ros2]:
    """A :class:`Ros2` shared by the tests of one module (one loop queried by several tests)."""
    with open_ros2(ros2_base_env, ros2_workspace, tmp_path_factory.mktemp('ros2')) as ros:
        yield ros
