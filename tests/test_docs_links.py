"""Every relative link of the README and of docs/*.md points to a file of the repository."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]

LINK = re.compile(r'\[[^\]]*\]\(([^)\s]+)\)')
FENCE = re.compile(r'^```.*?^```', flags=re.DOTALL | re.MULTILINE)
CODE = re.compile(r'`[^`\n]*`')


def broken_links(page: Path) -> list[str]:
    """The relative link targets of ``page`` that do not exist (code is not searched)."""
    text = CODE.sub('', FENCE.sub('', page.read_text()))
    out = []
    for target in LINK.findall(text):
        if re.match(r'[a-z][a-z0-9+.-]*:', target) or target.startswith('#'):
            continue  # https:, mailto:, an anchor in the same page
        path = target.split('#', 1)[0]
        if not (page.parent / path).exists():
            out.append(target)
    return out


@pytest.mark.parametrize('page', PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_relative_links_resolve(page: Path) -> None:
    assert broken_links(page) == []


def test_a_broken_link_is_found(tmp_path: Path) -> None:
    (tmp_path / 'there.md').write_text('x\n')
    page = tmp_path / 'page.md'
    page.write_text(
        '[ok](there.md) [anchor](there.md#a) [web](https://example.org/x) [same](#top)\n'
        '[gone](missing.md) `[code](not-a-link.md)`\n'
        '```\n[fenced](not-a-link-either.md)\n```\n'
    )
    assert broken_links(page) == ['missing.md']
