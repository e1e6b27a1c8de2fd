"""Rounding-error bound of the Lyapunov derivative ``dV/dt = 2 x^T P f`` in binary64.

The monitor judges the sign of ``dV/dt`` computed in floating point: a computed value above
the bound of this module cannot be rounding alone.  The bound holds over the whole binary64
range, subnormal results included (a settled state makes ``V`` and ``dV/dt`` subnormal, where
a bound proportional to the operands underflows to 0 and one subnormal ulp of rounding would
read as a positive derivative).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from servo_ros.errors import ConfigError

__all__ = ['EPS', 'ETA', 'dvdt_rounding_bound']

F64 = NDArray[np.float64]

EPS = float(np.finfo(np.float64).eps)
"""Machine epsilon of binary64, ``2^-52`` (twice the unit roundoff ``u``)."""
ETA = float(np.finfo(np.float64).smallest_subnormal)
"""Smallest positive subnormal binary64 number, ``2^-1074`` (the spacing of the subnormals)."""


def _states(name: str, a: ArrayLike, n: int | None) -> F64:
    x = np.asarray(a, dtype=np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or (n is not None and x.shape[1] != n):
        want = f'(m, {n})' if n is not None else '(m, n)'
        msg = f'{name}: shape {x.shape}, must be {want}'
        raise ConfigError(msg)
    return x


def dvdt_rounding_bound(X: ArrayLike, abs_p: ArrayLike, F: ArrayLike) -> F64:
    """Bound on the rounding error of ``2 x^T P f`` evaluated in binary64, per row [V/s].

    Parameters
    ----------
    X : array_like, shape (m, n) or (n,)
        States (the rows at which ``dV/dt`` was evaluated).
    abs_p : array_like, shape (n, n)
        ``|P|`` (element-wise absolute value of the Lyapunov matrix).
    F : array_like, shape (m, n) or (n,)
        The field ``f(x)`` as it was evaluated (the same floats ``dV/dt`` was computed from).

    Returns
    -------
    NDArray[np.float64], shape (m,)
        ``tol = (n^2 + 2) eps s + 2 n^2 eta (1 + mu)``, with ``s = |x|^T |P| |f|`` and
        ``mu`` the largest of ``max|x|``, ``max|P|``, ``max|f|`` of the row; always > 0.

    Raises
    ------
    ConfigError
        Shapes that do not agree.

    Notes
    -----
    Model (IEEE 754 binary64, round to nearest, gradual underflow; Higham, *Accuracy and
    Stability of Numerical Algorithms*, 2nd ed., 2002, sec. 2.1): a product is
    ``fl(a b) = a b (1 + d) + e`` with ``|d| <= u = eps/2``, ``|e| <= eta/2`` (half the
    subnormal spacing) and ``d e = 0``; a sum is ``fl(a + b) = (a + b)(1 + d)``, exact when
    the result is subnormal.  ``2 x^T P f`` (Wang 1979 eq. (34)) is a sum of ``N = n^2`` terms
    ``x_j P_jk f_k``, each two products, added in any order and doubled (exact).  Then

    * relative part: every term carries at most ``N + 1`` factors ``(1 + d)``, so the error
      is at most ``2 gamma_{N+1} s`` with ``gamma_k = k u / (1 - k u)``; with ``s`` itself
      computed (relative error ``gamma_{N+1}``) this is below ``(N + 2) eps s`` for every
      ``N < 10^7``;
    * absolute part: the second product of a term adds ``eta/2``, the first one's ``eta/2``
      is multiplied by the remaining factor (at most ``mu``): ``(eta/2)(1 + mu)`` per term,
      ``N eta (1 + mu)`` for the doubled sum.  The factor 2 in ``2 N eta (1 + mu)`` covers
      the ``(1 + O(N u))`` factors, the underflow of ``s`` itself and the rounding of the
      bound's own evaluation.

    The absolute part is only visible when ``s < 1e-290`` or so (``V`` near the subnormal
    range); above that the bound is the relative part.  It bounds the rounding of the
    evaluation of ``2 x^T P f`` from the given floats, not the rounding of ``f`` itself.
    """
    p = np.abs(np.asarray(abs_p, dtype=np.float64))
    if p.ndim != 2 or p.shape[0] != p.shape[1]:
        msg = f'abs_p: shape {p.shape}, must be square (n, n)'
        raise ConfigError(msg)
    n = p.shape[0]
    x = np.abs(_states('X', X, n))
    f = np.abs(_states('F', F, n))
    if f.shape != x.shape:
        msg = f'F: shape {f.shape}, must equal the shape of X {x.shape}'
        raise ConfigError(msg)
    big = n * n
    s = np.einsum('ij,jk,ik->i', x, p, f)
    mu = np.maximum(np.maximum(x.max(axis=1), f.max(axis=1)), float(p.max()))
    return np.asarray((big + 2) * EPS * s + 2.0 * big * ETA * (1.0 + mu), dtype=np.float64)
