"""The package's architecture, checked on its source: layers, one owner of the topic names.

Layers, from the inside out: an arrow (an import, at any level of a module, also inside a
function) may only point to the same or a lower layer, so the graph between the top-level
folders has no cycle.  Below ``ros`` (the rclpy plumbing) nothing imports rclpy, and
``nodes`` holds the nodes only.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

from servo_ros import interface

PKG = Path(__file__).resolve().parents[1] / 'servo_ros'
TOOLS = PKG.parent / 'tools'
"""Benchmarks and fault injectors: outside the package, outermost (they may import it all)."""
LAYERS = (
    ('errors', 'extras', 'interface', 'cdr', '__init__'),
    ('core',),
    ('bag', 'reproduction'),
    ('offline', 'viewer'),
    ('ros',),
    ('nodes',),
    ('cli',),
)
"""Top-level modules and folders of ``servo_ros``, innermost first."""
RANK = {name: i for i, names in enumerate(LAYERS) for name in names}
ROS = ('rclpy', 'rcl_interfaces', 'std_msgs', 'sensor_msgs', 'diagnostic_msgs', 'std_srvs')
TOPICS = tuple(
    getattr(interface, n)
    for n in (
        'JOINT_STATES',
        'COMMAND',
        'CONTROLLER_STATE',
        'REFERENCE',
        'TRACKING',
        'LYAPUNOV',
        'CLOCK',
        'RECORDER_PROGRESS',
        'MONITOR_PROGRESS',
        'PLANT_START',
        'DIAGNOSTICS',
    )
)


def _top(path: Path) -> str:
    return path.relative_to(PKG).parts[0].removesuffix('.py')


def _imports(tree: ast.AST) -> Iterator[tuple[int, str]]:
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
            if n.module == 'servo_ros':
                yield from ((n.lineno, f'servo_ros.{a.name}') for a in n.names)
            else:
                yield n.lineno, n.module
        elif isinstance(n, ast.Import):
            yield from ((n.lineno, a.name) for a in n.names)


def _sources() -> list[Path]:
    return sorted(PKG.rglob('*.py'))


def test_the_package_never_imports_the_tools() -> None:
    """The installed package works without the repository: no import of ``tools`` in it,
    and no ``git`` run from it."""
    bad = []
    for p in _sources():
        tree = ast.parse(p.read_text())
        for line, mod in _imports(tree):
            if mod.split('.')[0] in ('tools', 'tests'):
                bad.append(f'{p.relative_to(PKG.parent)}:{line}: {mod}')
        for c in _code_strings(tree):
            if c.value == 'git':
                bad.append(f'{p.relative_to(PKG.parent)}:{c.lineno}: runs git')
    assert not bad, '\n'.join(bad)
    assert sorted(q.name for q in TOOLS.iterdir() if q.is_dir() and q.name != '__pycache__') == [
        'bench',
        'faults',
    ]


def test_every_top_level_module_has_a_layer() -> None:
    tops = {_top(p) for p in _sources()}
    assert tops <= set(RANK), sorted(tops - set(RANK))


def test_imports_point_inwards_only() -> None:
    """No arrow from a lower layer to a higher one (which also rules out cycles)."""
    bad = []
    for p in _sources():
        src = _top(p)
        for line, mod in _imports(ast.parse(p.read_text())):
            parts = mod.split('.')
            if parts[0] != 'servo_ros' or len(parts) < 2:
                continue
            dst = parts[1] if parts[1] in RANK else '__init__'
            if RANK[dst] > RANK[src]:
                bad.append(f'{p.relative_to(PKG.parent)}:{line}: {src} -> {mod}')
    assert not bad, '\n'.join(bad)


def test_nothing_below_the_plumbing_imports_ros() -> None:
    bad = []
    for p in _sources():
        if RANK[_top(p)] >= RANK['ros']:
            continue
        for line, mod in _imports(ast.parse(p.read_text())):
            if mod.split('.')[0] in ROS:
                bad.append(f'{p.relative_to(PKG.parent)}:{line}: {mod}')
    assert not bad, '\n'.join(bad)


def _code_strings(tree: ast.AST) -> Iterator[ast.Constant]:
    """String constants that are not documentation (docstrings, attribute docstrings)."""
    docs = {
        id(n.value)
        for n in ast.walk(tree)
        if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)
    }
    for n in ast.walk(tree):
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs:
            yield n


@pytest.mark.parametrize('topic', TOPICS)
def test_a_topic_name_is_spelled_only_in_the_interface(topic: str) -> None:
    """``servo_ros.interface`` owns the names: code elsewhere (the tools too) imports them.

    A relative name with a slash (``turntable/command``) or any absolute name
    (``/clock``) found in a string of the code is a second spelling; one-word relative
    names (``clock``, ``reference``) are also node names and roles, so they are left out.
    """
    forms = {'/' + topic.lstrip('/')} | ({topic} if '/' in topic.strip('/') else set())
    bad = []
    for p in [*_sources(), *sorted(TOOLS.rglob('*.py'))]:
        if p == PKG / 'interface.py':
            continue
        for c in _code_strings(ast.parse(p.read_text())):
            v = str(c.value)
            if any(v == f or (f.count('/') >= 2 and f in v) for f in forms) or any(
                f'{f} ' in v or f'{f})' in v or v.endswith(f) for f in forms if f[0] == '/'
            ):
                bad.append(f'{p.relative_to(PKG.parent)}:{c.lineno}: {v[:60]!r}')
    assert not bad, '\n'.join(bad)


def test_the_scan_sees_a_second_spelling(tmp_path: Path) -> None:
    """The topic check is not blind: a literal in code is found, a docstring is not."""
    tree = ast.parse('"""On /turntable/command."""\nX = "/turntable/command"\n')
    assert [c.value for c in _code_strings(tree)] == ['/turntable/command']


def test_the_nodes_folder_holds_only_nodes() -> None:
    """Each module of ``servo_ros/nodes`` is one node: a class on rclpy's ``Node`` (or on
    the plumbing's ``ServoNode``) and its ``main``; the plumbing lives in ``servo_ros/ros``."""
    bad = []
    for p in sorted((PKG / 'nodes').glob('*.py')):
        if p.name == '__init__.py':
            continue
        tree = ast.parse(p.read_text())
        nodes = [
            c.name
            for c in tree.body
            if isinstance(c, ast.ClassDef)
            and any(isinstance(b, ast.Name) and b.id in ('Node', 'ServoNode') for b in c.bases)
        ]
        mains = [f for f in tree.body if isinstance(f, ast.FunctionDef) and f.name == 'main']
        if len(nodes) != 1 or len(mains) != 1:
            bad.append(f'{p.name}: node classes {nodes}, main() {len(mains)}')
    assert not bad, '\n'.join(bad)


def test_a_qos_profile_is_built_only_in_ros_qos() -> None:
    """``servo_ros.ros.qos`` owns the QoS: the nodes, the recorder, the player and the tools
    import it (a test's own controller, like a user's, may build its own)."""
    bad = []
    for p in [*_sources(), *sorted(TOOLS.rglob('*.py'))]:
        if p == PKG / 'ros' / 'qos.py':
            continue
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.Call) and getattr(n.func, 'id', None) == 'QoSProfile':
                bad.append(f'{p.relative_to(PKG.parent)}:{n.lineno}')
    assert not bad, '\n'.join(bad)


def test_one_spawner_starts_every_long_lived_process() -> None:
    """``servo_ros.ros.spawn.spawn`` (own process group, death with its parent) is the one
    ``Popen``: the launcher, replay, the bench and the fault injectors call it."""
    bad = []
    for p in [*_sources(), *sorted(TOOLS.rglob('*.py'))]:
        if p == PKG / 'ros' / 'spawn.py':
            continue
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.Call) and 'Popen' in (
                getattr(n.func, 'attr', None),
                getattr(n.func, 'id', None),
            ):
                bad.append(f'{p.relative_to(PKG.parent)}:{n.lineno}')
    assert not bad, '\n'.join(bad)
