"""The numerical core never imports rclpy (house rule: servo_ros/core/* is pure)."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import servo_ros.core

CORE_DIR = Path(servo_ros.core.__file__).parent
MODULES = sorted(m.name for m in pkgutil.iter_modules([str(CORE_DIR)]))

# A meta-path finder that refuses rclpy (and anything under it) before any import happens,
# then imports the core package and every module in it.
_SCRIPT = r"""
import importlib
import sys


class _Block:
    def find_spec(self, name, path=None, target=None):
        if name == 'rclpy' or name.startswith('rclpy.'):
            raise ImportError('rclpy is blocked: servo_ros.core must stay pure')
        return None


sys.meta_path.insert(0, _Block())
for mod in list(sys.modules):
    if mod == 'rclpy' or mod.startswith('rclpy.'):
        del sys.modules[mod]
import servo_ros.core
for name in sys.argv[1:]:
    importlib.import_module('servo_ros.core.' + name)
bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'))
assert not bad, bad
print('ok', len(sys.argv) - 1)
"""


def test_core_modules_are_found() -> None:
    # guard against an empty parametrisation making the purity test vacuous
    assert {'params', 'controller', 'loop', 'config', 'certify'} <= set(MODULES)


def test_every_core_module_imports_with_rclpy_blocked() -> None:
    proc = subprocess.run(
        [sys.executable, '-c', _SCRIPT, *MODULES],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f'ok {len(MODULES)}'


def test_the_blocker_works() -> None:
    # the same script must fail when something does import rclpy
    proc = subprocess.run(
        [sys.executable, '-c', _SCRIPT.replace('import servo_ros.core\n', 'import rclpy\n', 1)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode != 0
    assert 'rclpy is blocked' in proc.stderr


def test_no_core_source_mentions_an_rclpy_import() -> None:
    for path in sorted(CORE_DIR.glob('*.py')):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or '']
            else:
                continue
            assert not any(n == 'rclpy' or n.startswith('rclpy.') for n in names), path.name
