"""Append-only log of fixed-dtype rows that keeps one block in RAM and spills the rest to disk.

The plant records one row per step for its end-of-run files and figures (``plant.npz``,
``plant_realtime.npz``, the exact real-time statistics).  Kept in RAM, that grows with the
run (~10 MB per minute at 1 kHz); a :class:`SpillLog` holds only the block being filled
(:data:`BLOCK_ROWS` rows) and appends every full block to an unnamed temporary file, so the
node's memory stays flat however long it runs.  :meth:`SpillLog.array` reads everything back
once, at the end.

Rows have a numpy dtype: a structured one for records (``[('stamp_ns', '<i8'), ('theta',
'<f8'), ...]``: system-time stamps ~1.7e18 ns need int64, float64 holds integers exactly
only up to 2^53 ~ 9e15) or a plain one for a single column.  What goes to the file is the
block's raw bytes, so :meth:`SpillLog.array` returns bit for bit what was appended.

Pure Python and numpy (no rclpy).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import DTypeLike, NDArray

from servo_ros.errors import ConfigError, check_int_range

__all__ = ['BLOCK_ROWS', 'MAX_BLOCK_ROWS', 'SpillLog']

BLOCK_ROWS = 16_384
"""Default rows per block: 640 KiB of 40-byte step records (16 s at 1 kHz), one write to the
file per block; small enough to be negligible next to the interpreter (~70 MiB), large enough
that spilling costs nothing per step (one ``write`` of 640 KiB every 16 s)."""


MAX_BLOCK_ROWS = 1 << 24
"""Largest block [rows]: 640 MiB of 40-byte rows, far beyond what keeping memory flat needs."""


class SpillLog:
    """Rows of one dtype: the newest block in RAM, the older ones in a temporary file.

    Parameters
    ----------
    dtype : numpy dtype
        Dtype of a row (structured for records, plain for one column).
    block : int
        Rows kept in RAM, 1 .. :data:`MAX_BLOCK_ROWS`; a full block is appended to the file.
    directory : str or Path, optional
        Where the temporary file is created (default, or if it cannot be created there:
        ``$TMPDIR``).  The file has no name
        (``tempfile.TemporaryFile``): it disappears when :meth:`close` is called or the
        process ends, even if it is killed.

    Raises
    ------
    ConfigError
        ``block`` out of range, or a dtype that is empty or holds Python objects.

    Notes
    -----
    :meth:`append` writes into the preallocated block (one numpy item assignment) and, once
    per ``block`` rows, writes the block's bytes to the file without copying them.  The file
    is opened at the first spill: a log that never fills a block never touches the disk.
    """

    def __init__(
        self, dtype: DTypeLike, *, block: int = BLOCK_ROWS, directory: str | Path | None = None
    ) -> None:
        self.block = check_int_range('block', block, 1, MAX_BLOCK_ROWS)
        self.dtype = np.dtype(dtype)
        if self.dtype.itemsize == 0 or self.dtype.hasobject:
            msg = f'dtype {self.dtype}: must be a fixed-size dtype without Python objects'
            raise ConfigError(msg)
        self.directory = None if directory is None else os.fspath(directory)
        self._buf: NDArray[Any] = np.empty(block, dtype=self.dtype)
        self._bytes = self._buf.view(np.uint8)  # the same memory, for the file
        self._i = 0  # rows in the block
        self._spilled = 0  # rows in the file
        self._file: IO[bytes] | None = None
        self._first: Any = None
        self.closed = False

    # -- hot path ------------------------------------------------------------------------------
    def append(self, row: Any) -> None:
        """Append one row: a tuple of field values (structured dtype) or a scalar.

        After :meth:`close` the block is gone and this raises ``IndexError``.
        """
        i = self._i
        self._buf[i] = row
        i += 1
        if i == self.block:
            self._spill()
            i = 0
        self._i = i

    def _spill(self) -> None:
        if self._file is None:
            self._file = self._open()
        if self._spilled == 0:
            self._first = self._buf[0].copy()
        self._file.write(self._bytes.data)
        self._spilled += self.block

    def _open(self) -> IO[bytes]:
        """The temporary file: in ``directory``, or in ``$TMPDIR`` if that cannot hold one
        (gone, read-only): a run must not fail 16 s in for want of its run directory."""
        if self.directory is not None:
            try:
                return tempfile.TemporaryFile(dir=self.directory)  # closed in close()
            except OSError:
                pass
        return tempfile.TemporaryFile()  # closed in close()

    # -- access --------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._spilled + self._i

    @property
    def ram_bytes(self) -> int:
        """Bytes held in RAM for the rows (the block: fixed, whatever the length) [B]."""
        return int(self._buf.nbytes)

    @property
    def spilled(self) -> int:
        """Rows in the file."""
        return self._spilled

    @property
    def first(self) -> Any:
        """The first row (a copy); ``IndexError`` if the log is empty."""
        if self._spilled:
            return self._first.copy()
        if self._i:
            return self._buf[0].copy()
        msg = 'SpillLog is empty: no first row'
        raise IndexError(msg)

    @property
    def last(self) -> Any:
        """The newest row (a copy); ``IndexError`` if the log is empty."""
        if self._i:
            return self._buf[self._i - 1].copy()
        if self._spilled:  # the block was just spilled: its last row is still in the buffer
            return self._buf[self.block - 1].copy()
        msg = 'SpillLog is empty: no last row'
        raise IndexError(msg)

    def array(self) -> NDArray[Any]:
        """Every row, oldest first: the file read back, then the block (a new array).

        Costs ``len(self) * itemsize`` bytes of RAM: meant for the end of a run.
        """
        self._check_open()
        out: NDArray[Any] = np.empty(len(self), dtype=self.dtype)
        n = self._spilled
        if n:
            f = self._file
            assert f is not None  # rows were spilled, so the file exists
            f.flush()
            f.seek(0)
            view = out[:n].view(np.uint8).data
            got = 0
            while got < view.nbytes:
                k = f.readinto(view[got:])  # type: ignore[attr-defined]
                if not k:
                    msg = f'spill file: {got} of {view.nbytes} bytes read back'
                    raise OSError(msg)
                got += k
            f.seek(0, os.SEEK_END)
        out[n:] = self._buf[: self._i]
        return out

    def _check_open(self) -> None:
        if self.closed:
            msg = 'SpillLog is closed'
            raise ValueError(msg)

    # -- end -------------------------------------------------------------------------------
    def close(self) -> None:
        """Close (and so delete) the file and drop the block; idempotent."""
        if self._file is not None:
            self._file.close()
            self._file = None
        self.closed = True
        self._buf = self._buf[:0]
        self._bytes = self._bytes[:0]

    def __enter__(self) -> SpillLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
