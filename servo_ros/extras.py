"""Optional dependencies: which pip extra brings a module, and the error when it is absent.

The loop needs only ``install_requires`` and rclpy; the Foxglove bridge, the plots and the
Dask sweeps need a package more each (``setup.py`` ``extras_require``).  Whoever asks for one
of those features gets a one-line :class:`~servo_ros.errors.ConfigError` naming the feature
and the command that installs it, before anything starts, instead of an ``ImportError``
traceback from deep inside.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType

from servo_ros.errors import ConfigError

__all__ = ['EXTRAS', 'Extra', 'missing', 'require']


@dataclass(frozen=True)
class Extra:
    """An optional dependency.

    Attributes
    ----------
    pip : str
        What to ``pip install`` (the requirement of ``setup.py``'s extra).
    extra : str
        The project's extra that brings it (``pip install 'servo_ros[EXTRA]'``).
    """

    pip: str
    extra: str


EXTRAS: dict[str, Extra] = {
    'foxglove': Extra('foxglove-sdk>=0.30,<0.31', 'foxglove'),
    'matplotlib': Extra('matplotlib>=3.8,<4', 'report'),
    'distributed': Extra('dask[distributed]>=2024.1', 'robust'),
}
"""Top-level module -> the requirement that provides it (kept equal to ``setup.py`` by
``tests/test_extras.py``)."""


def missing(module: str, needed_by: str) -> str:
    """The one-line message for ``module`` absent, needed by ``needed_by`` (as typed)."""
    e = EXTRAS[module]
    return (
        f'{needed_by} needs the Python package {e.pip.split(">")[0].split("[")[0]!r}, which is '
        f"not installed here: pip install '{e.pip}' (or the project's [{e.extra}] extra)"
    )


def require(module: str, needed_by: str) -> ModuleType:
    """Import optional ``module`` (a key of :data:`EXTRAS`) for ``needed_by``.

    Raises
    ------
    ConfigError
        The module (not one of its own imports) is not installed.
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        raise ConfigError(missing(module, needed_by)) from None
