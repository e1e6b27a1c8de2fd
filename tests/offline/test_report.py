"""servo-ros report on synthetic bags (simulate -> loop bag -> report) and on bad input."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_ros.errors import BagError, BagFormatError, ConfigError
from servo_ros.offline.aligned import runs
from servo_ros.offline.record import load_run
from servo_ros.offline.report import (
    PLOT_FILES,
    ReportFiles,
    envelope,
    report_data,
    shadow_matrix,
    write_report,
    zoom_window,
)
from tests.offline.synth import write_simulated_bag

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp('bags')
    return {
        s: write_simulated_bag(s, d, s, duration=3.0)
        for s in ('large_step', 'conventional', 'sine_tracking')
    }


@pytest.fixture(scope='module')
def reports(bags: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp('reports')
    out = {}
    for s in ('large_step', 'conventional'):
        res = write_report(bags[s], d / s)
        assert isinstance(res, ReportFiles)
        out[s] = d / s
    return out


def _check_png(path: Path) -> None:
    import matplotlib.image as mpimg

    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 10_000, f'{path}: {len(data)} bytes'
    img = mpimg.imread(path)
    h, w = img.shape[:2]
    # figures are 10-15 in wide, 6.5-8.5 in high at 100 dpi
    assert 900 <= w <= 1600 and 550 <= h <= 900, (path, w, h)
    assert float(np.std(img[..., :3])) > 0.01, f'{path} is blank'


@pytest.mark.parametrize('which', ['large_step', 'conventional'])
def test_report_files_and_page(reports: dict[str, Path], which: str) -> None:
    out = reports[which]
    for name in PLOT_FILES:
        _check_png(out / name)
    page = (out / 'index.html').read_text(encoding='utf-8')
    assert page.startswith('<!DOCTYPE html>')
    srcs = set(re.findall(r'<img src="([^"]+)"', page))
    assert srcs == set(PLOT_FILES)  # every PNG referenced, relatively, and nothing else
    assert '<table class="checks">' in page
    for check in ('integrity', 'V recomputed', 'V decreases', 'settling', 'saturation order'):
        assert f'<td>{check}</td>' in page
    assert 'http://' not in page and 'https://' not in page  # self-contained


def test_verdicts_on_the_page(reports: dict[str, Path]) -> None:
    ok = (reports['large_step'] / 'index.html').read_text(encoding='utf-8')
    bad = (reports['conventional'] / 'index.html').read_text(encoding='utf-8')
    assert 'PASSED' in ok and 'class="fail"' not in ok
    assert 'FAILED' in bad
    assert re.search(r'<td>settling</td><td class="fail">fail</td><td>did not settle', bad)
    assert 'amplifier saturated' in bad


def test_report_data_coordinates(bags: dict[str, Path]) -> None:
    d = report_data(load_run(bags['large_step']))
    # Wang 1979 eq. (13): x1 = Kg delta, x2 = 10 omega (error form; the reference holds still)
    assert np.allclose(d.X[:, 0], d.params.effective_kg * d.error, rtol=1e-15, atol=0)
    assert d.hidden_known and d.V is not None
    # the published V is the quadratic form of the recorded state (same float64 arithmetic)
    assert np.allclose(d.lyap.V(d.X), d.V, rtol=1e-9, atol=1e-300)
    assert d.c_star == pytest.approx(d.c_star_recomputed, rel=1e-12)  # same search options
    assert not d.moving and zoom_window(d) is not None
    assert zoom_window(report_data(load_run(bags['sine_tracking']))) is None


def test_shadow_is_the_projection(bags: dict[str, Path]) -> None:
    # min over x3.. of V(x) is the Schur complement form: it never exceeds V and is reached
    d = report_data(load_run(bags['large_step']))
    P = d.lyap.P
    S = shadow_matrix(P)
    xa = d.X[:, :2]
    vs = np.einsum('ij,jk,ik->i', xa, S, xa)
    assert np.all(vs <= d.V * (1 + 1e-9) + 1e-300)
    hidden = -np.linalg.solve(P[2:, 2:], P[2:, :2] @ xa[0])
    x = np.concatenate([xa[0], hidden])
    assert float(x @ P @ x) == pytest.approx(vs[0], rel=1e-9)


def test_runs_and_envelope() -> None:
    f = np.array([False, True, True, False, True])
    assert runs(f) == [(1, 3), (4, 5)]
    assert runs(np.zeros(3, dtype=bool)) == []
    t = np.arange(100_000, dtype=np.float64)
    y = np.sin(t / 1000.0)
    y[54_321] = 5.0
    tt, yy = envelope(t, y)
    assert tt.size <= 20_000 and float(yy.max()) == 5.0  # peaks survive the decimation
    assert np.all(np.diff(tt) >= 0)


def test_embed_and_slice(bags: dict[str, Path], tmp_path: Path) -> None:
    res = write_report(bags['large_step'], tmp_path / 'r', embed=True, slice_time=0.05)
    page = res.html.read_text(encoding='utf-8')
    assert page.count('src="data:image/png;base64,') == len(PLOT_FILES)
    assert 'recorded values at t = 0.0500 s' in page
    with pytest.raises(ConfigError, match='slice_time'):
        write_report(bags['large_step'], tmp_path / 'r2', slice_time=99.0)


def test_bad_input(bags: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(BagError):
        write_report(tmp_path / 'nope', tmp_path / 'out')
    assert not (tmp_path / 'out').exists()  # nothing written for a missing bag
    foreign = tmp_path / 'foreign'
    foreign.mkdir()
    (foreign / 'metadata.yaml').write_text('hello: world\n')
    with pytest.raises(BagFormatError):
        write_report(foreign, tmp_path / 'out')
    cut = tmp_path / 'cut'
    shutil.copytree(bags['large_step'], cut)
    mcap = next(cut.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(BagFormatError):
        write_report(cut, tmp_path / 'out')
    f = tmp_path / 'file.txt'
    f.write_text('x')
    with pytest.raises(ConfigError, match='existing file'):
        write_report(bags['large_step'], f)
    with pytest.raises(ConfigError, match='bag directory'):
        write_report(bags['large_step'], bags['large_step'])


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-m', 'servo_ros.cli.main', 'report', *args],
        capture_output=True,
        text=True,
        check=False,
    )


def test_cli_json(bags: dict[str, Path], tmp_path: Path) -> None:
    r = _cli(str(bags['conventional']), '-o', str(tmp_path / 'r'), '--json')
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {'dir', 'files', 'html'}
    assert Path(out['html']).name == 'index.html'
    assert {Path(f).name for f in out['files']} == {*PLOT_FILES, 'index.html'}
    assert all(Path(f).is_file() for f in out['files'])


def test_cli_bad_input_is_one_line(tmp_path: Path) -> None:
    f = tmp_path / 'x.mcap'
    f.write_bytes(b'not a bag')
    for args in ((str(tmp_path / 'missing'), '-o', str(tmp_path / 'o')),
                 (str(f), '-o', str(tmp_path / 'o')),
                 (str(tmp_path), '-o', str(f))):  # fmt: skip
        r = _cli(*args)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert 'Traceback' not in r.stderr


def test_matplotlib_is_imported_lazily() -> None:
    code = (
        'import sys, servo_ros.cli.main as m, servo_ros.offline.report; m._parser(); '
        "print('matplotlib' in sys.modules)"
    )
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == 'False'
