"""The parameter table of docs/parameters.md is the generated one, and the only copy."""

from __future__ import annotations

from pathlib import Path

from servo_ros.core.paramdoc import markdown, shipped_values, table
from servo_ros.core.schema import PARAMETERS

ROOT = Path(__file__).resolve().parents[2]


def test_docs_page_is_generated() -> None:
    assert (ROOT / 'docs' / 'parameters.md').read_text() == markdown(), (
        'docs/parameters.md is stale: python -m servo_ros.core.paramdoc > docs/parameters.md'
    )


def test_the_readme_links_the_table_and_holds_no_copy() -> None:
    readme = (ROOT / 'README.md').read_text()
    assert '](docs/parameters.md)' in readme
    assert table()[0] not in readme  # a second copy would go stale


def test_every_parameter_has_its_shipped_value() -> None:
    shipped = shipped_values()
    assert set(shipped) == {p.name for p in PARAMETERS}
    assert shipped['watchdog_timeout'] == 0.5  # the shipped value, not the schema's fallback
