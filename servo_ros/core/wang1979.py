"""Wang 1979 (Wang Guangxiong, 1979): the turntable servo model and the numbers it prints.

State (eq. 13): ``x1 = 356 theta`` [V], ``x2 = 10 dtheta/dt`` [rad/s * 10], ``x3 = u_c`` [V].
The integral-correction stage is clamped at ``|u2| = |2 x1 + 7.12 x2 + x3| <= 6`` [V]; while
clamped its capacitor relaxes (eq. 6).  The switched field is eqs. (14)-(16) with the printed
coefficients.

Printed values are kept as read-only arrays (``*_PRINTED``); values computed here from the
printed model carry no suffix.  The printed ``P`` (eq. 31) is *not* what eq. (26) gives for the
printed ``U`` (eq. 30); :func:`check_printed_p` quantifies why (see its Notes).
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from servo_ros.core.lyapunov import (
    LyapunovFunction,
    as_states,
    linear_residual,
    modal_decomposition,
    modal_P,
)

__all__ = [
    'A_PRINTED',
    'EIGENVALUES_PRINTED',
    'KG',
    'KM_OVER_J',
    'PLANE_READINGS_PRINTED',
    'P_PRINTED',
    'R1C',
    'R2C',
    'TD',
    'THETA0_PRINTED',
    'U2_LIMIT',
    'U_PRINTED',
    'V_COEFFS_PRINTED',
    'V_REGION_PRINTED',
    'X0_PRINTED',
    'X2_FIELD_PRACTICE_PRINTED',
    'PrintedPCheck',
    'Region',
    'a_from_parameters',
    'check_printed_p',
    'field',
    'field_and_region',
    'lyapunov_eq26',
    'lyapunov_printed',
    'p_eq26',
    'physical_from_state',
    'region_of',
    'state_from_physical',
    'switching_function',
]


def _ro(values: ArrayLike) -> NDArray[np.float64]:
    arr: NDArray[np.float64] = np.array(values, dtype=np.float64)
    arr.flags.writeable = False
    return arr


def _ro_c(values: ArrayLike) -> NDArray[np.complex128]:
    arr: NDArray[np.complex128] = np.array(values, dtype=np.complex128)
    arr.flags.writeable = False
    return arr


# --- physical parameters, eqs. (2)-(12) -----------------------------------------------------
KM_OVER_J = 0.46
"""Torque coefficient over inertia Km/J [1/(s^2 V)], eq. (3)."""
KG = 356.0
"""Sensor + signal amplifier gain Kg [V/rad], eq. (7)."""
TD = 0.1
"""Derivative time constant Td [s], eq. (7)."""
R1C = 0.11
"""Integral-correction time constant R1 C [s], eq. (4)."""
R2C = 0.22
"""Relaxation time constant R2 C of the clamped stage [s], eq. (6)."""
GAIN_R2_R1 = 2.0
"""Proportional gain R2/R1 of the integral-correction stage [-], eq. (5)."""
U2_LIMIT = 6.0
"""Clamp of the integral-correction output u2 [V], eq. (6)."""

# --- printed model and numbers ----------------------------------------------------------------
A_PRINTED = _ro([[0.0, 35.6, 0.0], [-9.2, -32.75, -4.6], [9.1, 32.4, 0.0]])
"""Linear part of eqs. (14)-(16), printed in Wang 1979 eq. (28)."""
EIGENVALUES_PRINTED = _ro_c([-4.17, -14.29 + 12.4j, -14.29 - 12.4j])
"""Eigenvalues of A, printed in Wang 1979 eq. (29) (real parts to 2 decimals, imag to 1)."""
U_PRINTED = _ro_c(
    [
        [1.0 + 0j, 1.0 + 0j, 1.0 + 0j],
        [-0.117 + 0j, -0.401 + 0.348j, -0.401 - 0.348j],
        [-1.27 + 0j, 0.549 - 0.317j, 0.549 + 0.317j],
    ]
)
"""Eigenvector matrix, printed in Wang 1979 eq. (30) (first row = 1)."""
P_PRINTED = _ro([[1.3630, 2.2510, 0.2665], [2.2510, 7.2200, 0.7037], [0.2665, 0.7037, 0.8879]])
"""Lyapunov matrix, printed in Wang 1979 eq. (31)."""
V_COEFFS_PRINTED = (1.363, 7.22, 0.8879, 4.502, 0.533, 1.4074)
"""Coefficients of x1^2, x2^2, x3^2, x1x2, x1x3, x2x3 in V, printed in Wang 1979 eq. (32)."""
THETA0_PRINTED = 0.0087
"""Switch-on misalignment 0.5 deg [rad], printed in Wang 1979 Section V."""
X0_PRINTED = _ro([3.1, 0.0, 0.0])
"""Switch-on state x0 = (356 theta0, 0, 0), printed in Wang 1979 Section V."""
PLANE_READINGS_PRINTED = ((6.0, 80.0), (0.0, 40.0))
"""(x3 plane, V level) read off Fig. 3(a) and 3(b) of Wang 1979 (figure readings)."""
V_REGION_PRINTED = 40.0
"""Level the paper takes as the stability region, Wang 1979 Section V."""
X2_FIELD_PRACTICE_PRINTED = 3.5
"""x2 = 10 * 0.35 rad/s (20 deg/s) still stable in practice, Wang 1979 Section VI."""

# printed coefficients of eqs. (14)-(16)
_C_X1 = 35.6
_C_LIN = 4.6
_C_S2 = 7.12
_C_SAT2 = 27.6
_C_31 = 9.1
_C_32 = 32.4
_C_REL = 4.55


class Region(enum.IntEnum):
    """Operating region of the integral-correction stage (sign of the clamp)."""

    NEG_SAT = -1
    LINEAR = 0
    POS_SAT = 1


def state_from_physical(theta: float, theta_dot: float, u_c: float) -> NDArray[np.float64]:
    """State of eq. (13) from angle [rad], rate [rad/s] and capacitor voltage [V].

    Returns
    -------
    NDArray[np.float64], shape (3,)
        ``(356 theta, 10 theta_dot, u_c)``.
    """
    return np.array([KG * theta, 10.0 * theta_dot, u_c], dtype=np.float64)


def physical_from_state(x: ArrayLike) -> tuple[float, float, float]:
    """Inverse of :func:`state_from_physical`: (theta [rad], theta_dot [rad/s], u_c [V])."""
    s = as_states(x, 3)[0]
    return float(s[0] / KG), float(s[1] / 10.0), float(s[2])


def switching_function(X: ArrayLike) -> NDArray[np.float64]:
    """``s = 2 x1 + 7.12 x2 + x3`` = u2 [V] before the clamp, per row (Wang 1979 eq. 15, 33)."""
    x = as_states(X, 3)
    return np.asarray(2.0 * x[:, 0] + _C_S2 * x[:, 1] + x[:, 2], dtype=np.float64)


def region_of(X: ArrayLike) -> NDArray[np.int8]:
    """Region code per row: 0 linear (``|s| <= 6``), +1 / -1 clamped at +6 / -6 [V]."""
    s = switching_function(X)
    out = np.zeros(s.shape, dtype=np.int8)
    out[s > U2_LIMIT] = Region.POS_SAT
    out[s < -U2_LIMIT] = Region.NEG_SAT
    return out


def field_and_region(X: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.int8]]:
    """Switched field of Wang 1979 eqs. (14)-(16) and the region of each row.

    Parameters
    ----------
    X : array_like, shape (m, 3) or (3,)
        States ``(x1, x2, x3)``.

    Returns
    -------
    F : NDArray[np.float64], shape (m, 3)
        ``dx/dt``.
    region : NDArray[np.int8], shape (m,)
        As :func:`region_of`.

    Notes
    -----
    Linear (``|s| <= 6``): ``dx1 = 35.6 x2``, ``dx2 = -4.6 s``, ``dx3 = 9.1 x1 + 32.4 x2``.
    Clamped: ``dx2 = -27.6 sign(s)``, ``dx3 = 4.55 (-x3 + 6 sign(s))`` (eq. 15', 16').
    With the printed coefficients the field is continuous across ``|s| = 6`` up to the
    rounding 4.55 * 7.12 = 32.396 vs 32.4.
    """
    x = as_states(X, 3)
    s = 2.0 * x[:, 0] + _C_S2 * x[:, 1] + x[:, 2]
    reg = np.zeros(s.shape, dtype=np.int8)
    reg[s > U2_LIMIT] = Region.POS_SAT
    reg[s < -U2_LIMIT] = Region.NEG_SAT
    lin = reg == Region.LINEAR
    sg = reg.astype(np.float64)
    F = np.empty_like(x)
    F[:, 0] = _C_X1 * x[:, 1]
    F[:, 1] = np.where(lin, -_C_LIN * s, -_C_SAT2 * sg)
    F[:, 2] = np.where(lin, _C_31 * x[:, 0] + _C_32 * x[:, 1], _C_REL * (-x[:, 2] + U2_LIMIT * sg))
    return F, reg


def field(X: ArrayLike) -> NDArray[np.float64]:
    """Switched field of Wang 1979 eqs. (14)-(16), ``(m, 3) -> (m, 3)`` (see
    :func:`field_and_region`)."""
    return field_and_region(X)[0]


def a_from_parameters() -> NDArray[np.float64]:
    """Linear part of eqs. (9)-(13) from the physical parameters, unrounded.

    Returns
    -------
    NDArray[np.float64], shape (3, 3)
        ``[[0, 35.6, 0], [-9.2, -32.752, -4.6], [9.0909, 32.3636, 0]]``; eq. (28) prints it
        rounded (-32.75, 9.1, 32.4).
    """
    k = 10.0 * KM_OVER_J  # dx2/dt = -10 Km/J u2
    return np.array(
        [
            [0.0, KG / 10.0, 0.0],
            [-k * GAIN_R2_R1, -k * GAIN_R2_R1 * KG * TD / 10.0, -k],
            [1.0 / R1C, KG * TD / 10.0 / R1C, 0.0],
        ],
        dtype=np.float64,
    )


def p_eq26() -> NDArray[np.float64]:
    """``P = (U conj(U)^T)^-1`` (eq. 26) from our eigenvectors of the printed A (eq. 28),
    first row of ``U`` = 1 as in eq. (30)."""
    return modal_P(A_PRINTED, normalize='first_row')


def lyapunov_eq26() -> LyapunovFunction:
    """:class:`LyapunovFunction` of :func:`p_eq26`, named ``'P_eq26'``."""
    return LyapunovFunction(
        p_eq26(), 'P_eq26', 'Wang 1979 eq. (26) computed from eigenvectors of printed A eq. (28)'
    )


def lyapunov_printed() -> LyapunovFunction:
    """:class:`LyapunovFunction` of the printed ``P`` (eq. 31), named ``'P_printed'``."""
    return LyapunovFunction(P_PRINTED, 'P_printed', 'Wang 1979 eq. (31), printed')


@dataclass(frozen=True)
class PrintedPCheck:
    """How the printed P (eq. 31) relates to the modal construction (eq. 26).

    Attributes
    ----------
    p_from_printed_u : tuple of tuple of float
        eq. (26) evaluated on the printed U (eq. 30).
    max_abs_diff : float
        ``max|P_printed - p_from_printed_u|``.
    inv_p11_printed, inv_p11_required : float
        ``(P^-1)_11`` of the printed P, and the value ``sum_j |U_1j|^2 = n`` that every
        first-row-normalised U forces (``P^-1 = U conj(U)^T``).
    modal_offdiag : float
        ``max_{i != j} |(conj(U)^T P U)_ij| / max_i (conj(U)^T P U)_ii`` for unit eigenvectors
        of the printed A: 0 for any eq. (26) P, whatever the eigenvector scaling.
    scaling_fit_residual : float
        Max residual of the best least-squares fit of the printed P by eq. (26) with free
        positive weights per mode (``P = U^-H D U^-1``, D diagonal, conjugate modes equal).
    linear_residual : float
        :func:`servo_ros.core.lyapunov.linear_residual` of the printed P and A.
    is_lyapunov : bool
        ``A^T P + P A`` negative definite for the printed P and printed A.
    eq32_consistent : bool
        eq. (32) coefficients equal ``(P11, P22, P33, 2P12, 2P13, 2P23)`` of eq. (31) to
        the printed digits.
    """

    p_from_printed_u: tuple[tuple[float, ...], ...]
    max_abs_diff: float
    inv_p11_printed: float
    inv_p11_required: float
    modal_offdiag: float
    scaling_fit_residual: float
    linear_residual: float
    is_lyapunov: bool
    eq32_consistent: bool

    def __post_init__(self) -> None:
        if self.max_abs_diff < 0.0 or self.modal_offdiag < 0.0:
            msg = 'PrintedPCheck: differences must be >= 0'
            raise ValueError(msg)

    def to_dict(self) -> dict[str, object]:
        """Plain-data form for reports."""
        return asdict(self)


def check_printed_p() -> PrintedPCheck:
    """Test whether the printed P (eq. 31) is a modal P (eq. 26) under any normalisation.

    Notes
    -----
    For a diagonalisable ``A`` every modal ``P`` -- eq. (26) with any scaling of the
    eigenvectors -- is ``U^-H D U^-1`` with D diagonal positive, so ``conj(U)^T P U`` must be
    diagonal.  With the paper's first-row normalisation ``P^-1 = U conj(U)^T`` has
    ``(P^-1)_11 = sum_j |U_1j|^2 = 3``.  Transposes and conjugates of eq. (26) give the same
    real P; ``U^T conj(U)`` is complex.  The fields of this result measure both tests.
    """
    U = np.asarray(U_PRINTED)
    p_u = np.linalg.inv(U @ U.conj().T).real
    p_u = 0.5 * (p_u + p_u.T)
    pp = np.asarray(P_PRINTED)
    dec = modal_decomposition(A_PRINTED, normalize='unit')
    Uu = dec.U
    gram = Uu.conj().T @ pp @ Uu
    diag = np.abs(np.diag(gram))
    off = np.abs(gram - np.diag(np.diag(gram)))
    # free weights per mode; conjugate modes share a weight so that P stays real
    Ui = np.linalg.inv(Uu)
    lam = dec.eigenvalues
    groups: list[list[int]] = []
    for j in range(lam.size):
        for g in groups:
            if abs(lam[g[0]] - np.conj(lam[j])) < 1e-9 * max(1.0, abs(lam[j])):
                g.append(j)
                break
        else:
            groups.append([j])
    basis = [
        sum((np.outer(Ui[j].conj(), Ui[j]) for j in g), np.zeros((3, 3))).real for g in groups
    ]
    iu = np.triu_indices(3)
    M = np.column_stack([b[iu] for b in basis])
    w, *_ = np.linalg.lstsq(M, pp[iu], rcond=None)
    fit_res = float(np.max(np.abs(M @ w - pp[iu])))
    m = np.asarray(A_PRINTED).T @ pp + pp @ np.asarray(A_PRINTED)
    c = V_COEFFS_PRINTED
    from_p = (pp[0, 0], pp[1, 1], pp[2, 2], 2 * pp[0, 1], 2 * pp[0, 2], 2 * pp[1, 2])
    # eq. (32) prints 3-5 significant digits: compare to half a unit of the 4th decimal of P
    eq32 = all(abs(a - b) <= 1.1e-3 for a, b in zip(c, from_p, strict=True))
    return PrintedPCheck(
        p_from_printed_u=tuple(tuple(float(v) for v in row) for row in p_u),
        max_abs_diff=float(np.max(np.abs(pp - p_u))),
        inv_p11_printed=float(np.linalg.inv(pp)[0, 0]),
        inv_p11_required=float(np.sum(np.abs(U[0]) ** 2)),
        modal_offdiag=float(np.max(off) / np.max(diag)),
        scaling_fit_residual=fit_res,
        linear_residual=linear_residual(pp, A_PRINTED),
        is_lyapunov=bool(np.max(np.linalg.eigvalsh(0.5 * (m + m.T))) < 0.0),
        eq32_consistent=eq32,
    )
