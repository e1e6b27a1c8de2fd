"""The Lyapunov function and certified region of the loop actually configured.

Glue between :mod:`~servo_ros.core.loop` (the real switched field) and the generic
:mod:`~servo_ros.core.lyapunov` / :mod:`~servo_ros.core.region` machinery; the monitor node,
``simulate`` and ``check`` all call these, so they agree on V and c*.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.loop import LoopModel
from servo_ros.core.lyapunov import LyapunovFunction, lyapunov_P, modal_P
from servo_ros.core.params import LoopParams
from servo_ros.core.region import CertifiedLevel, SearchOptions, certified_level

__all__ = ['Certificate', 'PMethod', 'certify', 'loop_lyapunov', 'loop_region', 'region_label']


class PMethod(enum.Enum):
    """How P is obtained for a loop."""

    EQ26 = 'eq26'
    """From the eigenvectors, first row normalised to 1 (Wang 1979 eq. (26))."""
    LYAPUNOV_EQ = 'lyapunov_eq'
    """From ``A^T P + P A = -I``."""


def loop_lyapunov(params: LoopParams, method: PMethod = PMethod.EQ26) -> LyapunovFunction:
    """The quadratic Lyapunov function of the loop's linear part, in analysis coordinates."""
    A = LoopModel(params).linear_matrix()
    if method is PMethod.EQ26:
        P = modal_P(A, normalize='first_row')
        prov = "Wang 1979 eq. (26) from the eigenvectors of the loop's A (first row = 1)"
    else:
        P = lyapunov_P(A)
        prov = "A^T P + P A = -I for the loop's A"
    return LyapunovFunction(P=P, name=f'P_{method.value}', provenance=prov)


def region_label(params: LoopParams) -> object:
    """A labeller ``X -> int`` of saturation regions: bit 0 amplifier, 1 integral, 2 power."""
    model = LoopModel(params)

    def label(X: NDArray[np.float64]) -> NDArray[np.int64]:
        s = model.saturation_state(X)
        out: NDArray[np.int64] = (
            s['amplifier'].astype(np.int64)
            + 2 * s['integral'].astype(np.int64)
            + 4 * s['power'].astype(np.int64)
        )
        return out

    return label


def loop_region(
    params: LoopParams,
    lyap: LyapunovFunction,
    *,
    options: SearchOptions | None = None,
) -> CertifiedLevel:
    """c* of ``lyap`` along the loop's real switched field (whole state space)."""
    model = LoopModel(params)
    return certified_level(
        lyap,
        model.field,
        options=options,
        region_of=region_label(params),  # type: ignore[arg-type]
    )


@dataclass(frozen=True)
class Certificate:
    """V, the switched field and c* of one loop: what the monitor evaluates each sample.

    ``abs_p`` is ``|P|`` elementwise (for the rounding bound of dV/dt); ``c_star`` is NaN
    while it is being computed.
    """

    params: LoopParams
    lyap: LyapunovFunction
    model: LoopModel
    abs_p: NDArray[np.float64]
    c_star: float


def certify(
    params: LoopParams, method: PMethod, directions: int, *, region: bool = True
) -> Certificate:
    """Build the certificate of ``params`` (c* only if ``region``; it takes ~2 s for n = 8)."""
    lyap = loop_lyapunov(params, method)
    c = math.nan
    if region:
        c = loop_region(params, lyap, options=SearchOptions(n_directions=directions)).c_star
    return Certificate(params, lyap, LoopModel(params), np.abs(lyap.P), c)
