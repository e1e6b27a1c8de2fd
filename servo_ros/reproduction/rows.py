"""One comparison row: a printed value, the computed one, and the verdict with its reason."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

__all__ = ['Row', 'compare']

Verdict = Literal['matches', 'differs', 'n/a']


@dataclass(frozen=True)
class Row:
    """A reproduction line.

    Attributes
    ----------
    paper, item : str
        Which paper (``wang1979`` ...) and which printed quantity.
    printed : str
        The number as printed (or read off a figure).
    computed : str
        The code's value.
    verdict : {'matches', 'differs', 'n/a'}
        Within the printed precision or not.
    reason : str
        Why it matches (the tolerance used) or why it differs.
    """

    paper: str
    item: str
    printed: str
    computed: str
    verdict: Verdict
    reason: str

    def to_dict(self) -> dict[str, str]:
        """JSON form."""
        return asdict(self)


def compare(
    paper: str,
    item: str,
    printed: float,
    computed: float,
    *,
    tol: float,
    why_match: str,
    why_differ: str,
    digits: int = 5,
) -> Row:
    """Row with ``matches`` when ``|computed - printed| <= tol``."""
    ok = abs(computed - printed) <= tol
    return Row(
        paper=paper,
        item=item,
        printed=f'{printed:.{digits}g}',
        computed=f'{computed:.{digits}g}',
        verdict='matches' if ok else 'differs',
        reason=why_match if ok else why_differ,
    )
