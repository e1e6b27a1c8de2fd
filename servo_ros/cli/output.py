"""Plain-text tables and JSON output shared by the subcommands."""

from __future__ import annotations

import argparse
import json
import math
import sys
import textwrap
import time
from collections.abc import Iterable, Sequence
from typing import TextIO

__all__ = [
    'WIDTH',
    'Progress',
    'add_progress_arg',
    'column_widths',
    'fmt',
    'print_json',
    'say',
    'table',
    'to_jsonable',
    'wrap_text',
]


def fmt(value: object, digits: int = 6) -> str:
    """Format a value for a table cell."""
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float):
        if math.isnan(value) or math.isinf(value):
            return str(value)
        return f'{value:.{digits}g}'
    if isinstance(value, complex):
        return f'{value.real:.{digits}g}{value.imag:+.{digits}g}j'
    return str(value)


WIDTH = 100
"""Columns a table or paragraph may use [characters] (``--json`` is never shortened)."""

GAP = '  '
"""Space between two table columns."""

MIN_COLUMN = 12
"""Narrowest a wrapped column gets [characters] (unless its natural width is smaller)."""


def wrap_text(text: str, width: int = WIDTH, *, indent: str = '') -> list[str]:
    """``text`` as lines of at most ``width`` characters.

    Embedded newlines are kept as line breaks; a line is broken at spaces (after ``, `` and
    ``; `` preferably, as :func:`textwrap.wrap` does), a word longer than the width is cut.
    Continuation lines start with ``indent``.  An empty text gives one empty line.
    """
    text = str(text)
    if len(text) <= width and '\n' not in text:
        return [text]
    out: list[str] = []
    for i, part in enumerate(text.split('\n')):
        lines = textwrap.wrap(
            part,
            width=max(width, len(indent) + 1),
            initial_indent='' if i == 0 else indent,
            subsequent_indent=indent,
            break_on_hyphens=False,
        )
        out.extend(lines or [''])
    return out or ['']


def say(text: str, *, out: TextIO | None = None, width: int = WIDTH) -> None:
    """Print a paragraph wrapped to ``width`` columns."""
    stream = out if out is not None else sys.stdout
    for line in wrap_text(text, width):
        print(line, file=stream)


def column_widths(natural: Sequence[int], width: int = WIDTH, gap: int = len(GAP)) -> list[int]:
    """Widths for columns of ``natural`` widths so that a row fits ``width`` characters.

    Columns narrower than an equal share of what is left keep their width; the others share
    the rest in proportion to the square root of their natural widths (a long free-text
    column gets the most room without starving the others), none below :data:`MIN_COLUMN`
    (so a table of very many columns can still exceed ``width``: cells are never cut to
    nothing).
    """
    widths = list(natural)
    avail = width - gap * max(len(widths) - 1, 0)
    if sum(widths) <= avail:
        return widths
    wide = set(range(len(widths)))
    while True:  # fix the columns that fit an equal share of the room left to the wide ones
        room = avail - sum(widths[i] for i in range(len(widths)) if i not in wide)
        share = room / len(wide) if wide else 0
        fits = {i for i in wide if widths[i] <= share}
        if not fits:
            break
        wide -= fits
    if not wide:
        return widths
    if room < MIN_COLUMN * len(wide):  # no room for them all: each at the minimum
        for i in wide:
            widths[i] = MIN_COLUMN
        return widths
    while True:  # shares in proportion to sqrt(natural width): long text gets more room
        total = sum(math.sqrt(natural[i]) for i in wide)  # without starving the others
        low = {i for i in wide if room * math.sqrt(natural[i]) / total < MIN_COLUMN}
        if not low:
            break
        for i in low:
            widths[i] = MIN_COLUMN
        wide -= low
        room -= MIN_COLUMN * len(low)
    for i in wide:
        widths[i] = int(room * math.sqrt(natural[i]) / total)
    spare = room - sum(widths[i] for i in wide)  # rounding down: give the rest back
    for i in sorted(wide, key=lambda i: natural[i], reverse=True)[:spare]:
        widths[i] += 1
    return widths


def table(
    rows: Iterable[Sequence[object]],
    *,
    header: Sequence[str] | None = None,
    title: str | None = None,
    out: TextIO | None = None,
    width: int = WIDTH,
) -> None:
    """Print an aligned text table that fits ``width`` columns.

    Cells are formatted with :func:`fmt`; a cell wider than its column (see
    :func:`column_widths`) or holding newlines is wrapped onto continuation lines (the other
    cells of the row stay blank there); the title is wrapped too.  Machine-readable output
    is ``--json``, never this table.
    """
    stream = out if out is not None else sys.stdout
    cells = [[fmt(c) for c in r] for r in rows]
    if header is not None:
        cells.insert(0, list(header))
    if not cells:
        return
    ncol = max(map(len, cells))
    cells = [r + [''] * (ncol - len(r)) for r in cells]
    natural = [
        max(max(len(s) for s in c.split('\n')) for c in col) for col in zip(*cells, strict=True)
    ]
    widths = column_widths(natural, width)
    if title:
        say(title, out=stream, width=width)
    for j, r in enumerate(cells):
        wrapped = [wrap_text(c, widths[i]) for i, c in enumerate(r)]
        for k in range(max(map(len, wrapped))):
            parts = [(w[k] if k < len(w) else '').ljust(widths[i]) for i, w in enumerate(wrapped)]
            print(GAP.join(parts).rstrip(), file=stream)
        if j == 0 and header is not None:
            print(GAP.join('-' * w for w in widths), file=stream)
    print(file=stream)


def to_jsonable(value: object) -> object:
    """Convert numpy scalars/arrays, tuples and non-finite floats for ``json``."""
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        np = None  # type: ignore[assignment]
    if np is not None:
        if isinstance(value, np.ndarray):
            return to_jsonable(value.tolist())
        if isinstance(value, np.generic):
            return to_jsonable(value.item())
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, complex):
        return [value.real, value.imag]
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ('inf' if value > 0 else '-inf')
    return value


def print_json(value: object) -> None:
    """Print ``value`` as JSON on stdout."""
    json.dump(to_jsonable(value), sys.stdout, indent=2, sort_keys=False, allow_nan=False)
    sys.stdout.write('\n')


class Progress:
    """A live progress line on stderr for commands that take more than a few seconds.

    On a terminal the line is rewritten in place (``\\r``) and cleared by :meth:`done`;
    forced on a pipe (``force=True``, the commands' ``--progress``) each update is a line of
    its own.  Off (the default on a pipe), it prints nothing.  It never writes to stdout, so
    ``--json`` output stays machine-readable.

    Parameters
    ----------
    command : str
        Prefix of every line (``servo-ros reproduce``).
    force : bool
        Print even when stderr is not a terminal.
    stream : file, optional
        Where to write (default ``sys.stderr``).
    """

    def __init__(self, command: str, *, force: bool = False, stream: TextIO | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.enabled = self.tty or force
        self.command = command
        self.t0 = time.monotonic()
        self._width = 0

    def __call__(self, text: str) -> None:
        """Show ``text`` (with the elapsed wall time [s]) as the current step."""
        if not self.enabled:
            return
        line = f'{self.command}: [{time.monotonic() - self.t0:5.1f} s] {text}'
        if self.tty:
            line = line[: WIDTH - 1]
            pad = ' ' * max(self._width - len(line), 0)
            self.stream.write(f'\r{line}{pad}')
            self._width = len(line)
        else:
            self.stream.write(line + '\n')
        self.stream.flush()

    def done(self) -> None:
        """Clear the live line (terminal only)."""
        if self.enabled and self.tty and self._width:
            self.stream.write('\r' + ' ' * self._width + '\r')
            self.stream.flush()
            self._width = 0


def add_progress_arg(p: argparse.ArgumentParser) -> None:
    """``--progress``: the live line on stderr also when it is not a terminal."""
    p.add_argument(
        '--progress',
        action='store_true',
        help='progress lines on stderr even when it is not a terminal (always on a terminal)',
    )
