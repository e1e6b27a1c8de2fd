"""Plain-text tables and JSON output shared by the subcommands."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable, Sequence
from typing import TextIO

__all__ = ['fmt', 'print_json', 'table', 'to_jsonable']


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


def table(
    rows: Iterable[Sequence[object]],
    *,
    header: Sequence[str] | None = None,
    title: str | None = None,
    out: TextIO | None = None,
) -> None:
    """Print an aligned text table."""
    stream = out if out is not None else sys.stdout
    cells = [[fmt(c) for c in r] for r in rows]
    if header is not None:
        cells.insert(0, list(header))
    if not cells:
        return
    widths = [max(len(r[i]) for r in cells if i < len(r)) for i in range(max(map(len, cells)))]
    if title:
        print(title, file=stream)
    for j, r in enumerate(cells):
        print('  '.join(c.ljust(widths[i]) for i, c in enumerate(r)).rstrip(), file=stream)
        if j == 0 and header is not None:
            print('  '.join('-' * w for w in widths), file=stream)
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
