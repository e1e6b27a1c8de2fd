"""Quadratic Lyapunov functions V = x^T P x: the modal construction of Wang 1979 and checks.

Generic in the state dimension ``n``.  States are rows: an array ``X`` of shape ``(m, n)``
holds ``m`` states, and a field is a vectorised callable ``f(X) -> (m, n)``.

The modal construction (Wang 1979, Section IV): with ``U`` the matrix of eigenvectors of ``A``
(``x = U y``, eq. 19), ``V = conj(y)^T y = ||y||^2`` (eq. 22) becomes ``V = x^T P x`` with
``P = (U conj(U)^T)^-1`` (eq. 26), and along ``dx/dt = A x``
``dV/dt = sum_i 2 Re(lambda_i) |y_i|^2`` (eq. 24).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from servo_ros.errors import ConfigError, DesignError

__all__ = [
    'Field',
    'LyapunovFunction',
    'ModalDecomposition',
    'Normalize',
    'V',
    'as_states',
    'check_lyapunov_matrix',
    'dVdt',
    'linear_residual',
    'lyapunov_P',
    'modal_P',
    'modal_decomposition',
]

Field = Callable[[NDArray[np.float64]], NDArray[np.float64]]
"""A vectorised vector field: states ``(m, n)`` -> time derivatives ``(m, n)``."""

Normalize = Literal['first_row', 'unit']

_DISTINCT_TOL = 1e-8  # relative separation below which eigenvalues count as repeated
_ZERO_PIVOT_TOL = 1e-9  # |u_1j| below this times max|u_j| counts as a zero first component
_IMAG_TOL = 1e-9  # relative imaginary residue of (U conj(U)^T)^-1 tolerated


def _square_real(name: str, A: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(A)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] == 0:
        msg = f'parameter {name!r} has shape {arr.shape}: must be a non-empty square matrix'
        raise ConfigError(msg)
    if np.iscomplexobj(arr):
        msg = f'parameter {name!r} is complex: a real matrix is required'
        raise ConfigError(msg)
    out = np.array(arr, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        msg = f'parameter {name!r} has non-finite entries: all entries must be finite'
        raise ConfigError(msg)
    return out


def check_lyapunov_matrix(name: str, P: ArrayLike) -> NDArray[np.float64]:
    """Return ``P`` as a symmetric positive definite float array, or raise :class:`ConfigError`.

    Parameters
    ----------
    name : str
        Parameter name used in the error message.
    P : array_like, shape (n, n)
        Candidate matrix; symmetric to a relative 1e-9 (it is symmetrised).

    Returns
    -------
    NDArray[np.float64]
        ``(P + P^T) / 2``.
    """
    arr = _square_real(name, P)
    scale = max(float(np.max(np.abs(arr))), 1e-300)
    asym = float(np.max(np.abs(arr - arr.T))) / scale
    if asym > 1e-9:
        msg = f'parameter {name!r} is not symmetric: relative asymmetry {asym:.3g} > 1e-9'
        raise ConfigError(msg)
    sym = 0.5 * (arr + arr.T)
    try:
        np.linalg.cholesky(sym)
    except np.linalg.LinAlgError:
        lam_min = float(np.min(np.linalg.eigvalsh(sym)))
        msg = f'parameter {name!r} is not positive definite: smallest eigenvalue {lam_min:.6g}'
        raise ConfigError(msg) from None
    return sym


def as_states(X: ArrayLike, n: int) -> NDArray[np.float64]:
    """Return ``X`` as a float array of shape ``(m, n)``; one state ``(n,)`` becomes ``(1, n)``."""
    arr = np.atleast_2d(np.asarray(X, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != n:
        msg = f'states X have shape {np.shape(X)}: must be (m, {n}) or ({n},)'
        raise ConfigError(msg)
    return arr


@dataclass(frozen=True)
class ModalDecomposition:
    """Eigenvalues and normalised eigenvector matrix of a real matrix (Wang 1979 eq. 19-21).

    Attributes
    ----------
    eigenvalues : NDArray[np.complex128], shape (n,)
        ``lambda_i``, the diagonal of ``Lambda`` (eq. 21).
    U : NDArray[np.complex128], shape (n, n)
        Column ``j`` is the eigenvector of ``lambda_j`` (eq. 19: ``x = U y``).
    normalize : {'first_row', 'unit'}
        ``'first_row'``: component ``pivot_rows[j]`` of column ``j`` equals 1 (the paper's
        eq. 30 has the whole first row equal to 1); ``'unit'``: every column has 2-norm 1.
    pivot_rows : tuple of int
        Row set to 1 per column (``'first_row'`` only; ``-1`` for ``'unit'``).  Differs from 0
        where the first component vanished and the largest-magnitude component was used.
    """

    eigenvalues: NDArray[np.complex128]
    U: NDArray[np.complex128]
    normalize: Normalize
    pivot_rows: tuple[int, ...]

    def __post_init__(self) -> None:
        n = self.eigenvalues.shape[0]
        if self.eigenvalues.ndim != 1 or self.U.shape != (n, n) or len(self.pivot_rows) != n:
            msg = (
                f'ModalDecomposition: eigenvalues {self.eigenvalues.shape}, U {self.U.shape}, '
                f'{len(self.pivot_rows)} pivots are inconsistent: need (n,), (n, n), n'
            )
            raise ConfigError(msg)

    @property
    def used_fallback_pivot(self) -> bool:
        """True when some column could not be normalised on its first component."""
        return self.normalize == 'first_row' and any(p != 0 for p in self.pivot_rows)


def modal_decomposition(A: ArrayLike, *, normalize: Normalize) -> ModalDecomposition:
    """Eigen-decompose a real matrix with distinct eigenvalues and normalise its eigenvectors.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Real system matrix (eq. 17).
    normalize : {'first_row', 'unit'}
        Eigenvector scaling, see :class:`ModalDecomposition`.  With ``'first_row'`` a column
        whose first component is zero (``|u_1j| <= 1e-9 max|u_j|``) is normalised on its
        largest-magnitude component instead, with a :class:`RuntimeWarning` saying so.

    Returns
    -------
    ModalDecomposition

    Raises
    ------
    DesignError
        If two eigenvalues coincide (relative separation < 1e-8): eq. (20) needs distinct ones.
    """
    a = _square_real('A', A)
    if normalize not in ('first_row', 'unit'):
        msg = f"parameter 'normalize' = {normalize!r} is invalid: allowed 'first_row', 'unit'"
        raise ConfigError(msg)
    lam, vec = np.linalg.eig(a)
    lam = np.asarray(lam, dtype=np.complex128)
    vec = np.asarray(vec, dtype=np.complex128)
    n = lam.size
    scale = max(1.0, float(np.max(np.abs(lam))))
    if n > 1:
        gaps = np.abs(lam[:, None] - lam[None, :])
        np.fill_diagonal(gaps, np.inf)
        gap = float(np.min(gaps))
        if gap < _DISTINCT_TOL * scale:
            msg = (
                f'matrix A has repeated eigenvalues (min separation {gap:.3g} < '
                f'{_DISTINCT_TOL:g} * {scale:.3g}): the modal P of Wang 1979 eq. (26) needs '
                'distinct eigenvalues'
            )
            raise DesignError(msg)
    if normalize == 'unit':
        U = vec / np.linalg.norm(vec, axis=0)
        return ModalDecomposition(lam, U, 'unit', tuple([-1] * n))
    pivots: list[int] = []
    U = np.empty_like(vec)
    for j in range(n):
        col = vec[:, j]
        mag = np.abs(col)
        if mag[0] > _ZERO_PIVOT_TOL * float(np.max(mag)):
            p = 0
        else:
            # first index within 1e-6 of the maximum, so conjugate columns pick the same row
            p = int(np.flatnonzero(mag >= (1.0 - 1e-6) * float(np.max(mag)))[0])
        pivots.append(p)
        U[:, j] = col / col[p]
    if any(p != 0 for p in pivots):
        text = (
            'modal_decomposition: eigenvector first component is zero for columns '
            f'{[j for j, p in enumerate(pivots) if p != 0]}; normalised on the '
            f'largest-magnitude component instead (rows {pivots})'
        )
        warnings.warn(text, RuntimeWarning, stacklevel=2)
    return ModalDecomposition(lam, U, 'first_row', tuple(pivots))


def modal_P(A: ArrayLike, *, normalize: Normalize) -> NDArray[np.float64]:
    """Modal Lyapunov matrix ``P = (U conj(U)^T)^-1`` of Wang 1979 eq. (26).

    Parameters
    ----------
    A : array_like, shape (n, n)
        Real system matrix with distinct eigenvalues.
    normalize : {'first_row', 'unit'}
        Eigenvector scaling (see :func:`modal_decomposition`).  ``P`` depends on it: a
        different scaling weights the modal coordinates differently.

    Returns
    -------
    NDArray[np.float64], shape (n, n)
        Real, symmetric, positive definite ``P``.

    Raises
    ------
    DesignError
        Repeated eigenvalues, or a result that is not real symmetric PD.

    Notes
    -----
    Wang 1979 eq. (25)-(26): ``V = conj(y)^T y = x^T conj(U^-1)^T U^-1 x``.  ``P`` is a
    Lyapunov matrix for ``A`` iff all ``Re(lambda_i) < 0`` (eq. 24); that is not checked here.
    """
    dec = modal_decomposition(A, normalize=normalize)
    U = dec.U
    try:
        Pc = np.linalg.inv(U @ U.conj().T)
    except np.linalg.LinAlgError:
        msg = 'modal_P: the eigenvector matrix U is singular (defective A)'
        raise DesignError(msg) from None
    scale = float(np.max(np.abs(Pc)))
    imag = float(np.max(np.abs(Pc.imag))) / scale
    if imag > _IMAG_TOL:
        msg = f'modal_P: (U conj(U)^T)^-1 has relative imaginary part {imag:.3g} > {_IMAG_TOL:g}'
        raise DesignError(msg)
    P = np.ascontiguousarray(0.5 * (Pc.real + Pc.real.T))
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        msg = 'modal_P: the result is not positive definite (ill-conditioned U)'
        raise DesignError(msg) from None
    return P


def lyapunov_P(A: ArrayLike, Q: ArrayLike | None = None) -> NDArray[np.float64]:
    """Solve the Lyapunov equation ``A^T P + P A = -Q`` (``Q = I`` by default).

    python-control's ``lyap(A^T, Q)`` solves it, with its SciPy (Bartels-Stewart) method
    pinned, so that the certificate does not depend on whether slycot is installed.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Real Hurwitz matrix.
    Q : array_like, shape (n, n), optional
        Symmetric positive definite right-hand side; identity when omitted.

    Returns
    -------
    NDArray[np.float64], shape (n, n)
        Symmetric positive definite ``P``.

    Raises
    ------
    DesignError
        If ``A`` is not Hurwitz (then no PD solution exists).
    """
    a = _square_real('A', A)
    n = a.shape[0]
    q = np.eye(n) if Q is None else check_lyapunov_matrix('Q', Q)
    if q.shape != a.shape:
        msg = f"parameter 'Q' has shape {q.shape}: must match A {a.shape}"
        raise ConfigError(msg)
    re_max = float(np.max(np.linalg.eigvals(a).real))
    if re_max >= 0.0:
        msg = f'lyapunov_P: A is not Hurwitz (max Re(lambda) = {re_max:.6g} >= 0)'
        raise DesignError(msg)
    import control  # here, not at the top: it takes seconds to import (the monitor uses eq26)

    P = np.asarray(control.lyap(a.T, q, method='scipy'), dtype=np.float64)
    return np.ascontiguousarray(0.5 * (P + P.T), dtype=np.float64)


def V(P: ArrayLike, X: ArrayLike) -> NDArray[np.float64]:
    """Quadratic form ``V(x) = x^T P x`` for each row of ``X`` (Wang 1979 eq. 18).

    Parameters
    ----------
    P : array_like, shape (n, n)
    X : array_like, shape (m, n) or (n,)

    Returns
    -------
    NDArray[np.float64], shape (m,)
    """
    p = np.asarray(P, dtype=np.float64)
    x = as_states(X, p.shape[0])
    return np.asarray(np.einsum('ij,jk,ik->i', x, p, x), dtype=np.float64)


def _eval_field(field_fn: Field, x: NDArray[np.float64]) -> NDArray[np.float64]:
    f = np.asarray(field_fn(x), dtype=np.float64)
    if f.shape != x.shape:
        msg = f'field returned shape {f.shape} for states of shape {x.shape}: must be equal'
        raise ConfigError(msg)
    return f


def dVdt(P: ArrayLike, X: ArrayLike, field_fn: Field) -> NDArray[np.float64]:
    """Derivative ``dV/dt = 2 x^T P f(x)`` along a field, for each row of ``X`` (eq. 34).

    Parameters
    ----------
    P : array_like, shape (n, n)
    X : array_like, shape (m, n) or (n,)
    field_fn : callable
        Vectorised field ``f(X) -> (m, n)``.

    Returns
    -------
    NDArray[np.float64], shape (m,)
    """
    p = np.asarray(P, dtype=np.float64)
    x = as_states(X, p.shape[0])
    f = _eval_field(field_fn, x)
    return np.asarray(2.0 * np.einsum('ij,jk,ik->i', x, p, f), dtype=np.float64)


def linear_residual(P: ArrayLike, A: ArrayLike) -> float:
    """Residual of the modal identity ``dV/dt = sum_i 2 Re(lambda_i) |y_i|^2`` (eq. 24).

    The eigenvectors of ``A`` are scaled so that ``diag(conj(U)^T P U) = 1``; then
    ``V = ||y||^2`` holds iff ``conj(U)^T P U = I`` and eq. (24) holds iff
    ``conj(U)^T (A^T P + P A) U = diag(2 Re(lambda))``.

    Parameters
    ----------
    P : array_like, shape (n, n)
        Symmetric positive definite matrix.
    A : array_like, shape (n, n)
        Real matrix with distinct eigenvalues.

    Returns
    -------
    float
        ``max(max|conj(U)^T P U - I|, max|conj(U)^T (A^T P + P A) U - diag(2 Re lambda)|
        / max|lambda|)``: 0 up to rounding for a modal ``P`` (eq. 26, any eigenvector scaling),
        of order 1 for a ``P`` that is not modal.
    """
    p = check_lyapunov_matrix('P', P)
    dec = modal_decomposition(A, normalize='unit')
    a = _square_real('A', A)
    U = dec.U
    w = np.einsum('ij,ik,kj->j', U.conj(), p, U).real
    U = U / np.sqrt(w)
    gram = U.conj().T @ p @ U
    lhs = U.conj().T @ (a.T @ p + p @ a) @ U
    rhs = np.diag(2.0 * dec.eigenvalues.real)
    lam_scale = float(np.max(np.abs(dec.eigenvalues)))
    r_gram = float(np.max(np.abs(gram - np.eye(a.shape[0]))))
    r_dot = float(np.max(np.abs(lhs - rhs))) / max(lam_scale, 1e-300)
    return max(r_gram, r_dot)


def _readonly(a: ArrayLike) -> NDArray[np.float64]:
    out: NDArray[np.float64] = np.array(a, dtype=np.float64, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class LyapunovFunction:
    """A quadratic Lyapunov candidate ``V = x^T P x`` with its provenance.

    Attributes
    ----------
    P : NDArray[np.float64], shape (n, n)
        Symmetric positive definite matrix (stored read-only).
    name : str
        Short label, e.g. ``'P_eq26'``.
    provenance : str
        Where ``P`` comes from, e.g. ``'Wang 1979 eq. (31), printed'``.
    """

    P: NDArray[np.float64]
    name: str
    provenance: str = ''
    _chol: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p = _readonly(check_lyapunov_matrix('P', self.P))
        object.__setattr__(self, 'P', p)
        object.__setattr__(self, '_chol', _readonly(np.linalg.cholesky(p)))
        if not self.name:
            msg = "parameter 'name' = '' is invalid: must be a non-empty string"
            raise ConfigError(msg)

    @property
    def n(self) -> int:
        """State dimension."""
        return int(self.P.shape[0])

    @property
    def cholesky(self) -> NDArray[np.float64]:
        """Lower-triangular ``L`` with ``P = L L^T`` (read-only)."""
        return self._chol

    def V(self, X: ArrayLike) -> NDArray[np.float64]:
        """``x^T P x`` per row of ``X`` (see :func:`V`)."""
        return V(self.P, X)

    def dVdt(self, X: ArrayLike, field_fn: Field) -> NDArray[np.float64]:
        """``2 x^T P f(x)`` per row of ``X`` (see :func:`dVdt`)."""
        return dVdt(self.P, X, field_fn)

    def is_lyapunov_for(self, A: ArrayLike) -> bool:
        """True when ``A^T P + P A`` is negative definite (V decreases along ``dx/dt = A x``)."""
        a = _square_real('A', A)
        m = a.T @ self.P + self.P @ a
        return bool(np.max(np.linalg.eigvalsh(0.5 * (m + m.T))) < 0.0)

    def to_dict(self) -> dict[str, object]:
        """Plain-data form (lists and strings) for reports."""
        return {'name': self.name, 'provenance': self.provenance, 'P': self.P.tolist()}
