"""Fixtures and markers of the fault-injection suite (issue 6).

Markers: ``faults`` (the whole suite, ``make faults``), ``fast_faults`` (the subset that runs
in ``make test``, under 2 minutes), ``ros`` (spawns ROS 2 processes), ``netns`` (needs
network namespaces: root and iproute2; skipped with the reason otherwise).

A plain ``pytest`` (no ``-m``, no path inside ``tests/faults``) deselects every fault test
that is not ``fast_faults``, so that ``make test`` stays short; ``pytest tests/faults -m
faults`` runs everything.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tools.faults.netns import NetnsLink, cleanup_stale, unavailable

HERE = Path(__file__).resolve().parent


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line('markers', 'faults: the fault-injection suite (make faults)')
    config.addinivalue_line(
        'markers', 'fast_faults: fast subset of the fault suite, part of make test (< 2 min)'
    )
    config.addinivalue_line(
        'markers', 'netns: needs network namespaces (root, iproute2); skipped otherwise'
    )


def _inside(arg: str) -> bool:
    path = Path(arg.split('::', 1)[0]).resolve()
    return path == HERE or HERE in path.parents


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption('markexpr', '') or any(_inside(a) for a in config.args):
        return
    keep, drop = [], []
    for it in items:
        mine = HERE in Path(str(it.path)).resolve().parents
        if mine and it.get_closest_marker('fast_faults') is None:
            drop.append(it)
        else:
            keep.append(it)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    """Single-host tests: discovery limited to this machine (every run has its own domain)."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


@pytest.fixture
def netns_link() -> Iterator[Callable[..., NetnsLink]]:
    """Factory of namespace pairs; every one made is destroyed at the end of the test."""
    why = unavailable()
    if why:
        pytest.skip(f'network namespaces cannot be made here: {why}')
    cleanup_stale()
    made: list[NetnsLink] = []

    def make(*, relay: bool = False) -> NetnsLink:
        link = NetnsLink.new(relay=relay, n=len(made))
        link.destroy()  # a leftover of this pid (a killed earlier session)
        made.append(link)
        return link.create()

    try:
        yield make
    finally:
        for link in made:
            link.destroy()
        assert not any(link.path(s).exists() for link in made for s in 'abr')
