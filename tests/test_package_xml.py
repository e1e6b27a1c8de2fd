"""``package.xml``: a valid format 3 manifest that declares what the code imports (issue 9).

``rosdep install --from-paths src`` installs what ``package.xml`` declares, so an import the
manifest misses leaves a ROS user's install broken, and a declared package the code no longer
imports is installed for nothing.  The imports are collected with :mod:`ast` (every
``import``, also inside functions: the launch file and the optional paths import lazily);
ROS packages are declared by their own name, Python libraries by their rosdep keys
(:data:`PYTHON_KEYS`, checked against ros/rosdistro ``rosdep/python.yaml``, commit 8468e88).
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_XML = ROOT / 'package.xml'
OURS = ('servo_ros', 'tests', 'tools')
"""The repository's own packages (the tools run from it: benchmarks, fault injectors)."""
RUNTIME_DIRS = ('servo_ros', 'launch')
"""What a ``colcon build`` installs and runs: the package and the launch file."""
TEST_DIRS = ('tests', 'examples', 'tools')

PYTHON_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'pytest': 'python3-pytest',
    'rosbags': 'python3-rosbags-pip',
    'mcap_ros2': 'mcap-ros2-support',
    'control': 'python-control-pip',
    'websockets': 'python3-websockets',
}
"""Python import name -> rosdep key (rosdep/python.yaml)."""
NO_KEY = {
    'mcap': 'mcap',
    'zstandard': 'zstandard',
    'lz4': 'lz4',
    'foxglove': 'foxglove-sdk',
    'distributed': 'dask',
    'threadpoolctl': 'threadpoolctl',
}
"""Python libraries without a rosdep key (import name -> pip name): pip, from setup.py."""
OPTIONAL = {
    'matplotlib': 'servo-ros report only (pip extra "report")',
    'zstandard': 'reading bags with zstd-compressed chunks only',
    'lz4': 'reading bags with lz4-compressed chunks only',
    'foxglove': 'the Foxglove bridge node only (pip extra "foxglove")',
    'distributed': 'servo-ros robust --dask only (pip extra "robust")',
    'threadpoolctl': 'servo-ros robust only, one BLAS thread per task (pip extra "robust")',
    'websockets': 'make bench ARGS=--only=bridge only (its independent Foxglove client)',
}
"""Imported at run time on an optional path only: must not be an exec_depend."""
TOOLS = {
    'exec_depend': {'ros2launch': '`ros2 launch` runs launch/servo_loop.launch.py'},
    'test_depend': {
        'python3-pytest-timeout': 'pytest plugin (setup.cfg: timeout)',
        'python3-mypy': 'make typecheck',
        'python3-ruff-pip': 'make lint',
        'python3-colcon-common-extensions': 'tests build the package with colcon',
    },
}
"""Declared dependencies that are run as tools, not imported."""
DEP_TAGS = (
    'build_depend',
    'build_export_depend',
    'buildtool_depend',
    'buildtool_export_depend',
    'exec_depend',
    'depend',
    'doc_depend',
    'test_depend',
    'conflict',
    'replace',
)
ORDER = re.compile(
    r'name version description (maintainer )+(license )+(url )*(author )*'
    rf'(({"|".join(DEP_TAGS)}) )*(group_depend )*(member_of_group )*(export )?'
)
"""The element sequence of REP 149's package_format3.xsd."""
NAME = re.compile(r'[a-z](_?[a-z0-9]+)*')
VERSION = re.compile(r'(0|[1-9][0-9]*)\.(0|[1-9][0-9]*)\.(0|[1-9][0-9]*)')


def _root() -> ET.Element:
    return ET.parse(PACKAGE_XML).getroot()


def declared(tag: str) -> list[str]:
    """The dependencies of one kind (``depend`` counts as every kind)."""
    root = _root()
    return [e.text.strip() for e in root.findall(tag) + root.findall('depend') if e.text]


def imports(dirs: Iterable[str]) -> dict[str, set[str]]:
    """Top-level names of the absolute imports below ``dirs`` -> files that import them."""
    out: dict[str, set[str]] = {}
    for d in dirs:
        for path in sorted((ROOT / d).rglob('*.py')):
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for n in names:
                    top = n.split('.')[0]
                    if top not in sys.stdlib_module_names and top not in OURS:
                        out.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return out


def key_of(module: str) -> str | None:
    """The rosdep key of an import (a ROS package's own name), None without a key."""
    if module in NO_KEY:
        return None
    return PYTHON_KEYS.get(module, module)


def _install_requires() -> list[str]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'install_requires':
            return [str(v) for v in ast.literal_eval(node.value)]
    return []


# -- structure ----------------------------------------------------------------------------------
def test_format_3_structure() -> None:
    root = _root()
    assert root.tag == 'package'
    assert root.attrib == {'format': '3'}
    assert '<?xml-model href="http://download.ros.org/schema/package_format3.xsd"' in (
        PACKAGE_XML.read_text()
    )
    seq = ''.join(f'{child.tag} ' for child in root)
    assert ORDER.fullmatch(seq), f'element order does not follow package_format3.xsd: {seq}'
    assert NAME.fullmatch(root.findtext('name', '')), root.findtext('name')
    assert root.findtext('name') == 'servo_ros'
    assert VERSION.fullmatch(root.findtext('version', ''))
    assert (root.findtext('description') or '').strip()
    for m in root.findall('maintainer'):
        assert re.fullmatch(r'[^@\s]+@[^@\s]+', m.attrib.get('email', '')), m.attrib
        assert (m.text or '').strip()
    assert [(lic.text or '').strip() for lic in root.findall('license')] == ['Apache-2.0']
    assert root.findtext('export/build_type') == 'ament_python'


def test_no_duplicate_or_empty_dependency() -> None:
    root = _root()
    for tag in DEP_TAGS:
        deps = [(e.text or '').strip() for e in root.findall(tag)]
        assert all(deps), f'empty <{tag}>'
        assert len(deps) == len(set(deps)), f'duplicate <{tag}>: {deps}'
        for d in deps:
            assert re.fullmatch(r'[a-z0-9][a-z0-9_.+-]*', d), f'<{tag}>{d}: not a rosdep key'


def test_version_matches_setup_py() -> None:
    text = (ROOT / 'setup.py').read_text()
    m = re.search(r"version='([^']+)'", text)
    assert m is not None
    assert _root().findtext('version') == m.group(1)


def test_catkin_pkg_parses_and_validates() -> None:
    """The parser colcon and rosdep use (catkin_pkg, REP 149) accepts it without warnings."""
    parse = pytest.importorskip('catkin_pkg.package')
    warnings: list[str] = []
    pkg = parse.parse_package(str(PACKAGE_XML), warnings=warnings)
    pkg.validate(warnings=warnings)
    assert warnings == []
    assert pkg.package_format == 3
    assert pkg.get_build_type() == 'ament_python'


def test_xmllint_against_the_format_3_xsd() -> None:
    """Needs xmllint and a local copy of package_format3.xsd (+ package_common.xsd)."""
    xsd = os.environ.get('SERVO_ROS_PACKAGE_XSD', '')
    if not shutil.which('xmllint') or not Path(xsd).is_file():
        pytest.skip('xmllint or SERVO_ROS_PACKAGE_XSD (package_format3.xsd) not available')
    p = subprocess.run(
        ['xmllint', '--noout', '--schema', xsd, str(PACKAGE_XML)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr


# -- declared vs imported ---------------------------------------------------------------------
def test_every_run_time_import_is_an_exec_depend() -> None:
    exec_deps = set(declared('exec_depend'))
    missing = {}
    for mod, files in sorted(imports(RUNTIME_DIRS).items()):
        key = key_of(mod)
        if key is None or mod in OPTIONAL:
            continue
        if key not in exec_deps:
            missing[key] = sorted(files)[:3]
    assert not missing, (
        f'imported at run time but not <exec_depend> in package.xml: {missing} (a ROS package '
        'by its name; a Python library: add its rosdep key to PYTHON_KEYS, or to NO_KEY)'
    )


def test_optional_imports_are_not_exec_depends() -> None:
    exec_deps = set(declared('exec_depend'))
    wrong = [m for m in OPTIONAL if (key_of(m) or m) in exec_deps]
    assert not wrong, f'optional at run time, yet <exec_depend>: {wrong}'


def test_libraries_without_a_key_come_from_setup_py() -> None:
    reqs = {re.split(r'[<>=!~\[ ;]', r, maxsplit=1)[0].lower() for r in _install_requires()}
    used = imports(RUNTIME_DIRS)
    for mod, pip_name in NO_KEY.items():
        if mod in used and mod not in OPTIONAL:
            assert pip_name in reqs, f'{mod}: no rosdep key, and not in setup.py install_requires'


def test_every_exec_depend_is_imported_or_a_tool() -> None:
    used = {key_of(m) for m in imports(RUNTIME_DIRS)}
    unused = [
        d for d in declared('exec_depend') if d not in used and d not in TOOLS['exec_depend']
    ]
    assert not unused, f'<exec_depend> that nothing under {RUNTIME_DIRS} imports: {unused}'


def test_every_test_import_is_declared() -> None:
    have = set(declared('exec_depend')) | set(declared('test_depend'))
    missing = {}
    for mod, files in sorted(imports(TEST_DIRS).items()):
        key = key_of(mod)
        if key is not None and key not in have:
            missing[key] = sorted(files)[:3]
    assert not missing, f'imported by the tests but not declared in package.xml: {missing}'


def test_every_test_depend_is_used_by_the_tests() -> None:
    used = {key_of(m) for m in imports(TEST_DIRS)}
    unused = [
        d for d in declared('test_depend') if d not in used and d not in TOOLS['test_depend']
    ]
    assert not unused, f'<test_depend> that no test imports: {unused}'
    again = set(declared('test_depend')) & set(declared('exec_depend'))
    assert not again, f'both exec_depend and test_depend: {sorted(again)}'


def test_the_key_table_agrees_with_the_imports() -> None:
    """The tables only hold libraries the code imports (no stale entries)."""
    used = set(imports(RUNTIME_DIRS)) | set(imports(TEST_DIRS))
    stale = sorted((set(PYTHON_KEYS) | set(NO_KEY) | set(OPTIONAL)) - used)
    assert not stale, f'listed but imported nowhere: {stale}'
