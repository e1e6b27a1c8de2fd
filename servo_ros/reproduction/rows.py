"""One comparison row: a printed value, the computed one, and the verdict with its reason."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

__all__ = ['Row', 'check', 'compare', 'fmt', 'method']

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


def fmt(value: float | None, spec: str = '.4g', *, none: str = 'none') -> str:
    """``value`` formatted with ``spec``, or ``none`` when it is absent (None)."""
    return none if value is None else format(value, spec)


def check(
    paper: str,
    item: str,
    printed: str,
    computed: str,
    ok: bool,
    *,
    why_match: str,
    why_differ: str,
) -> Row:
    """Row whose verdict is the computed test ``ok`` (a printed claim that is not a number)."""
    return Row(
        paper=paper,
        item=item,
        printed=printed,
        computed=computed,
        verdict='matches' if ok else 'differs',
        reason=why_match if ok else why_differ,
    )


def method(paper: str, item: str, computed: str, reason: str, *, printed: str = 'method') -> Row:
    """Row of a method the paper states without a number to compare with (verdict ``n/a``)."""
    return Row(
        paper=paper, item=item, printed=printed, computed=computed, verdict='n/a', reason=reason
    )
