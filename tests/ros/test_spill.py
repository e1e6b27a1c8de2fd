"""SpillLog: one block in RAM, the rest in an unnamed temporary file; exact round trip."""

from __future__ import annotations

import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from servo_ros.errors import ConfigError
from servo_ros.ros.spill import BLOCK_ROWS, MAX_BLOCK_ROWS, SpillLog

ROW = np.dtype([('stamp_ns', np.int64), ('a', np.float64), ('b', np.float64)])
STAMP0 = 1_797_000_000_123_456_789  # a system-time stamp [ns]: beyond float64's 2^53


def _rows(n: int) -> np.ndarray:
    """Reference rows; stamps 1 ms apart on top of a real-time epoch stamp."""
    r = np.empty(n, dtype=ROW)
    k = np.arange(n, dtype=np.int64)
    r['stamp_ns'] = STAMP0 + k * 1_000_000 + (k % 7)  # odd ns: float64 would round them
    r['a'] = np.sin(k * 0.1)
    r['b'] = -(k * 0.25)
    return r


def _fill(log: SpillLog, rows: np.ndarray) -> None:
    for s, a, b in rows.tolist():
        log.append((s, a, b))


@pytest.mark.parametrize('n', [0, 1, 7, 8, 9, 16, 17, 24, 80])
def test_block_boundaries(n: int, tmp_path: Path) -> None:
    block = 8
    ref = _rows(n)
    log = SpillLog(ROW, block=block, directory=tmp_path)
    _fill(log, ref)
    assert len(log) == n
    assert log.spilled == (n // block) * block  # full blocks only, the moment they fill
    got = log.array()
    assert got.dtype == ROW and got.shape == (n,)
    assert got.tobytes() == ref.tobytes()
    if n:
        assert log.first.tobytes() == ref[0].tobytes()
        assert log.last.tobytes() == ref[-1].tobytes()
    else:
        with pytest.raises(IndexError):
            _ = log.first
        with pytest.raises(IndexError):
            _ = log.last
    log.close()


def test_round_trip_is_bit_exact(tmp_path: Path) -> None:
    # every float64 class: signed zero, subnormal, extremes, inf, NaN (with a payload)
    special = np.array(
        [0.0, -0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, math.inf,
         -math.inf, math.nan],
        dtype=np.float64,
    )  # fmt: skip
    payload_nan = np.array([0x7FF8_0000_DEAD_BEEF], dtype=np.uint64).view(np.float64)[0]
    vals = np.concatenate([special, [payload_nan], np.random.default_rng(1).normal(size=40)])
    ref = np.empty(vals.size, dtype=ROW)
    ref['stamp_ns'] = np.iinfo(np.int64).max - np.arange(vals.size)  # int64 to the last ns
    ref['a'], ref['b'] = vals, vals[::-1]
    log = SpillLog(ROW, block=5, directory=tmp_path)
    for row in ref:
        log.append(row)  # a structured row (np.void) is a row too
    assert log.array().view(np.uint8).tobytes() == ref.view(np.uint8).tobytes()


def test_scalar_dtype_and_reading_back_mid_run(tmp_path: Path) -> None:
    log = SpillLog(np.float64, block=4, directory=tmp_path)
    ref = np.arange(23, dtype=np.float64) * 0.1
    for x in ref[:10]:
        log.append(float(x))
    assert np.array_equal(log.array(), ref[:10])  # reading back ...
    for x in ref[10:]:
        log.append(float(x))  # ... leaves the file positioned for the next block
    got = log.array()
    assert got.dtype == np.float64 and got.tobytes() == ref.tobytes()
    assert log.first == ref[0] and log.last == ref[-1]


def test_the_file_is_unnamed_and_closed(tmp_path: Path) -> None:
    log = SpillLog(ROW, block=4, directory=tmp_path)
    _fill(log, _rows(10))
    assert log.spilled == 8
    assert list(tmp_path.iterdir()) == []  # nothing to clean up if the process is killed
    f = log._file
    assert f is not None and not f.closed
    log.close()
    assert f.closed and log.closed and log.ram_bytes == 0
    log.close()  # idempotent
    with pytest.raises(ValueError, match='closed'):
        log.array()
    with pytest.raises(IndexError):
        log.append((1, 2.0, 3.0))


def test_missing_directory_falls_back_to_tmpdir(tmp_path: Path) -> None:
    with SpillLog(ROW, block=2, directory=tmp_path / 'gone') as log:
        _fill(log, _rows(5))
        assert log.array().tobytes() == _rows(5).tobytes()


def test_memory_stays_one_block() -> None:
    block = 4096
    ref = _rows(10 * block)
    items = ref.tolist()
    log = SpillLog(ROW, block=block)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for row in items:
            log.append(row)
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    held = ref.nbytes  # 10 blocks: 1.6 MB, what a log in RAM would hold
    assert log.spilled == 10 * block and log.ram_bytes == block * ROW.itemsize
    # nothing accumulates per row: growth below one block (the file object: ~8 KiB)
    assert now - base < block * ROW.itemsize < held / 10 + 1
    assert peak - base < block * ROW.itemsize
    assert log.array().tobytes() == ref.tobytes()
    log.close()


def test_default_block_and_validation() -> None:
    log = SpillLog(ROW)
    assert log.block == BLOCK_ROWS and log.ram_bytes == BLOCK_ROWS * ROW.itemsize
    for bad in (0, -1, MAX_BLOCK_ROWS + 1, 2.5, True):
        with pytest.raises(ConfigError, match='block'):
            SpillLog(ROW, block=bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match='dtype'):
        SpillLog(object)
