"""servo_ros.extras: the optional packages, as ``setup.py`` lists them, and their absence."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

from servo_ros.errors import ConfigError
from servo_ros.extras import EXTRAS, missing, require

ROOT = Path(__file__).resolve().parents[1]


def _extras_require() -> dict[str, list[str]]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'extras_require':
            value = ast.literal_eval(node.value)
            assert isinstance(value, dict)
            return value
    raise AssertionError('setup.py has no literal extras_require')


@pytest.mark.parametrize('module', sorted(EXTRAS))
def test_each_optional_package_is_the_requirement_of_its_extra(module: str) -> None:
    e = EXTRAS[module]
    assert e.pip in _extras_require()[e.extra]


def test_require_names_the_feature_and_the_command_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    hide = tmp_path / 'foxglove'
    hide.mkdir()
    (hide / '__init__.py').write_text(
        "raise ModuleNotFoundError(\"No module named 'foxglove'\", name='foxglove')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, 'foxglove', raising=False)
    with pytest.raises(ConfigError) as exc:
        require('foxglove', '--foxglove')
    text = str(exc.value)
    assert text == missing('foxglove', '--foxglove')
    assert '\n' not in text
    assert text.startswith("--foxglove needs the Python package 'foxglove-sdk'")
    assert "pip install 'foxglove-sdk>=0.30,<0.31'" in text


def test_a_missing_import_inside_the_package_is_not_blamed_on_the_user(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Only the optional module itself absent is the user's to install; a broken install
    (one of its own imports missing) keeps its ImportError."""
    pkg = tmp_path / 'distributed'
    pkg.mkdir()
    (pkg / '__init__.py').write_text('import no_such_module_here\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, 'distributed', raising=False)
    with pytest.raises(ModuleNotFoundError, match='no_such_module_here'):
        require('distributed', '--dask')


@pytest.mark.parametrize(
    ('argv', 'needed_by', 'module'),
    [
        (['run', '--foxglove', '0', '--duration', '1'], '--foxglove', 'foxglove'),
        (['robust', '--samples', '10', '--dask', 'local:2'], '--dask', 'distributed'),
        (['report', 'bag', '-o', 'page'], 'servo-ros report', 'matplotlib'),
    ],
)
def test_cli_without_the_optional_package_is_one_line_status_2(
    tmp_path: Path, argv: list[str], needed_by: str, module: str
) -> None:
    hide = tmp_path / 'hide' / module
    hide.mkdir(parents=True)
    (hide / '__init__.py').write_text(
        f'raise ModuleNotFoundError("No module named {module!r}", name={module!r})\n'
    )
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join([str(hide.parent), str(ROOT)])}
    env['TMPDIR'] = str(tmp_path / 'tmp')
    (tmp_path / 'tmp').mkdir()
    p = subprocess.run(
        [sys.executable, '-m', 'servo_ros.cli.main', *argv],
        capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert p.stderr.splitlines() == [
        f'servo-ros {argv[0]}: error: {missing(module, needed_by)}'
    ], p.stderr
    assert list((tmp_path / 'tmp').iterdir()) == []  # nothing started, nothing left
    assert not (tmp_path / 'page').exists()
