"""Wang 1979 (Wang 1979): eigenvalues, P, the certified region and the switch-on simulations."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from servo_ros.core import wang1979 as w
from servo_ros.core.batch import integrate_field
from servo_ros.core.config import load_scenario
from servo_ros.core.loop import LoopModel
from servo_ros.core.lyapunov import LyapunovFunction
from servo_ros.core.params import Allocation
from servo_ros.core.region import SearchOptions, certified_level, plane_level
from servo_ros.core.simulate import ARCSEC, settle_time
from servo_ros.reproduction.rows import Row, check, compare

__all__ = ['p_row', 'plane_row', 'region_row', 'reproduce', 'simulate_paper_model']

PAPER = 'wang1979'
F64 = NDArray[np.float64]


def simulate_paper_model(
    field: object, X0: F64, *, duration: float, dt: float = 1e-4
) -> list[dict[str, object]]:
    """RK4 of a continuous 3-state field from the rows of ``X0``, 1-arcsec settling test.

    ``x1 = Kg theta`` with the paper's ``Kg`` unless the field is the conventional loop's, so
    the caller passes states whose ``x1 / KG`` is the angle (see :func:`reproduce`).
    """
    every = max(1, round(1e-3 / dt))
    X0 = np.atleast_2d(np.asarray(X0, dtype=np.float64))
    _, hist = integrate_field(field, X0, duration=duration, dt=dt, every=every)  # type: ignore[arg-type]
    assert hist is not None
    t = np.asarray(np.arange(hist.shape[0]) * dt * every, dtype=np.float64)
    out: list[dict[str, object]] = []
    for i in range(X0.shape[0]):
        theta = hist[:, i, 0] / w.KG
        st = settle_time(t, theta)
        out.append(
            {
                'converged': st is not None,
                'settle_time_s': st,
                'final_theta_arcsec': float(theta[-1] / ARCSEC),
                'max_abs_theta_deg': float(np.max(np.abs(theta)) * 180.0 / math.pi),
            }
        )
    return out


def _region(lyap: LyapunovFunction, opts: SearchOptions) -> dict[str, object]:
    full = certified_level(lyap, w.field, options=opts, region_of=w.region_of)
    p6 = plane_level(lyap, w.field, axis=2, value=6.0, options=opts, region_of=w.region_of)
    p0 = plane_level(lyap, w.field, axis=2, value=0.0, options=opts, region_of=w.region_of)

    def upper(X: F64) -> NDArray[np.bool_]:
        out: NDArray[np.bool_] = w.switching_function(X) > w.U2_LIMIT
        return out

    p6u = plane_level(lyap, w.field, axis=2, value=6.0, options=opts, restrict=upper)
    p0u = plane_level(lyap, w.field, axis=2, value=0.0, options=opts, restrict=upper)
    return {
        'c_star': full.c_star,
        'x_star': full.x_star,
        'plane_x3_6': p6.c_plane,
        'plane_x3_0': p0.c_plane,
        'plane_x3_6_upper_saturation_only': p6u.c_plane,
        'plane_x3_0_upper_saturation_only': p0u.c_plane,
        'verification_passed': full.verification.passed if full.verification else None,
        'runtime_s': full.runtime_s,
    }


def _settles(st: object) -> str:
    return f'settles in {st} s' if st is not None else 'does not settle within 1 arcsec'


def p_row(p26: F64, pp: F64, chk: w.PrintedPCheck) -> Row:
    """Wang 1979, eq. (31) beside the eq. (26) P; matches when P11, P22 agree to 4 decimals."""
    ok = bool(abs(p26[0, 0] - pp[0, 0]) <= 5e-5 and abs(p26[1, 1] - pp[1, 1]) <= 5e-5)
    return check(
        PAPER,
        'eq. (31) P from eq. (26)',
        f'P11 = {pp[0, 0]:.4f}, P22 = {pp[1, 1]:.4f}',
        f'P11 = {p26[0, 0]:.4f}, P22 = {p26[1, 1]:.4f}',
        ok,
        why_match='eq. (26) gives the printed P to its 4 decimals',
        why_differ='the printed P is no eq. (26) P for any eigenvector scaling: '
        f'(P^-1)_11 = {chk.inv_p11_printed:.3f}, must be {chk.inv_p11_required:.0f} '
        f'for a first-row-normalised U; off-diagonal modal coupling '
        f'{chk.modal_offdiag:.2f} (0 for eq. (26)). It is still a valid Lyapunov '
        f'matrix: A^T P + P A negative definite = {chk.is_lyapunov}',
    )


_P_NOTE = {
    'P_printed': 'the figure reading is not reproduced by the printed V',
    'P_eq26': "eq. (26) gives another V than the paper's (its printed P is no eq. (26) P, "
    'row eq. (31)), so its level need not be the one read off the figure',
}


def plane_row(plane: float, printed: float, name: str, c: float) -> Row:
    """Wang 1979, Fig. 3: the largest closed level on the plane ``x3 = plane`` (10 % figure)."""
    side = 'above' if c > printed else 'below'
    return compare(
        PAPER,
        f'Fig. 3 plane x3 = {plane:g}: largest closed V level ({name})',
        printed,
        c,
        tol=0.1 * printed,
        why_match='within 10 % of a level read off a figure',
        why_differ=f'{side} the reading by more than 10 %: inf V over the plane where u2 = +6 '
        f"and dV/dt >= 0 (the paper's case); {_P_NOTE[name]}",
    )


def region_row(name: str, c: float) -> Row:
    """Wang 1979, Section V: the certified level c* over the whole state space."""
    printed = w.V_REGION_PRINTED
    why = (
        "searching all of R^3 and both saturations: a state with V below the paper's level "
        'has dV/dt >= 0 off the two planes it examined'
        if c < printed
        else "the whole-space search certifies a level above the paper's"
    )
    return compare(
        PAPER,
        f'stability region V = {printed:g}, whole state space ({name})',
        printed,
        c,
        tol=0.1 * printed,
        why_match='within 10 % of the level taken from the figures',
        why_differ=why,
    )


QUICK_RK4_STEP = 1e-3
"""RK4 step of the switch-on simulations with ``quick`` [s] (else 1e-4 s).

The conventional loop's 10 s simulation is most of the run time (0.4 million calls of the
vectorised loop field on one state at 1e-4 s); at 1e-3 s it is ten times fewer calls, with
the same verdicts (the integral-first starts converge, the conventional one does not), but
the conventional run's largest angle differs (its saturated oscillation is not resolved the
same way), and settling times move by up to a step.
"""


def reproduce(
    *, quick: bool = False, progress: Callable[[str], None] | None = None
) -> tuple[dict[str, object], list[Row]]:
    """Reproduce Wang 1979; returns the JSON section and the table rows.

    Parameters
    ----------
    quick : bool
        Smaller region searches (2048 directions, 4000 verification points instead of 8192
        and 20000) and a coarser RK4 step in the switch-on simulations
        (:data:`QUICK_RK4_STEP`).
    progress : callable, optional
        Called with a short text before each slow step.
    """
    say = progress or (lambda _text: None)
    dt = QUICK_RK4_STEP if quick else 1e-4
    rows: list[Row] = []
    A = np.asarray(w.A_PRINTED)
    lam = np.linalg.eigvals(A)
    lam = lam[np.argsort(lam.imag)]
    pr = np.asarray(w.EIGENVALUES_PRINTED)
    pr = pr[np.argsort(pr.imag)]
    for i in range(3):
        rows.append(
            compare(
                PAPER,
                f'eq. (29) eigenvalue {i + 1}: real',
                pr[i].real,
                lam[i].real,
                tol=0.005,
                why_match='within the printed 2 decimals',
                why_differ='beyond the printed rounding',
            )
        )
    rows.append(
        compare(
            PAPER,
            'eq. (29) complex pair: |imag|',
            abs(pr[0].imag),
            abs(lam[0].imag),
            tol=0.05,
            why_match='within the printed 1 decimal',
            why_differ='beyond the printed rounding',
        )
    )
    chk = w.check_printed_p()
    p26 = w.p_eq26()
    pp = np.asarray(w.P_PRINTED)
    rows.append(p_row(p26, pp, chk))
    rows.append(
        Row(
            PAPER,
            'eq. (32) V coefficients vs eq. (31)',
            'consistent',
            str(chk.eq32_consistent),
            'matches' if chk.eq32_consistent else 'differs',
            'coefficients are (P11, P22, P33, 2P12, 2P13, 2P23) to the printed digits',
        )
    )
    opts = SearchOptions(n_directions=2048 if quick else 8192, n_verify=4000 if quick else 20000)
    lyaps = {'P_eq26': w.lyapunov_eq26(), 'P_printed': w.lyapunov_printed()}
    say('wang1979: certified levels (whole space and two planes, two P)')
    region = {k: _region(v, opts) for k, v in lyaps.items()}
    for plane, printed in w.PLANE_READINGS_PRINTED:
        for name in lyaps:
            c = region[name][f'plane_x3_{plane:g}_upper_saturation_only']
            assert isinstance(c, float)
            rows.append(plane_row(plane, printed, name, c))
    for name in lyaps:
        c = region[name]['c_star']
        assert isinstance(c, float)
        rows.append(region_row(name, c))
    x0 = np.asarray(w.X0_PRINTED).reshape(1, 3)
    v0 = {k: float(v.V(x0)[0]) for k, v in lyaps.items()}
    s0 = float(w.switching_function(x0)[0])
    x0_text = ', '.join(f'{x:g}' for x in w.X0_PRINTED)
    for name, v in v0.items():
        c = region[name]['c_star']
        assert isinstance(c, float)
        rows.append(
            Row(
                PAPER,
                f'switch-on x0 = ({x0_text}) inside the region ({name})',
                f'inside V = {w.V_REGION_PRINTED:g}',
                f'V(x0) = {v:.3f}, c* = {c:.3f}',
                'matches' if v < c else 'differs',
                'V(x0) < c*' if v < c else 'x0 lies outside the certified level',
            )
        )
    rows.append(
        Row(
            PAPER,
            'x0 above the switching line (integral stage saturated)',
            'yes',
            f'2x1 + 7.12x2 + x3 = {s0:.2f}',
            'matches' if s0 > w.U2_LIMIT else 'differs',
            f'saturated from the first instant when > {w.U2_LIMIT:g} V'
            if s0 > w.U2_LIMIT
            else f'not above {w.U2_LIMIT:g} V: the integral stage starts linear',
        )
    )
    xf = np.array([[float(w.X0_PRINTED[0]), w.X2_FIELD_PRACTICE_PRINTED, 0.0]])
    vf = {k: float(v.V(xf)[0]) for k, v in lyaps.items()}
    say(f'wang1979: switch-on simulations (RK4 step {dt:g} s)')
    paper_sim, fast_sim = simulate_paper_model(w.field, np.vstack([x0, xf]), duration=5.0, dt=dt)
    scn = load_scenario('paper')
    conv = replace(scn.loop, allocation=Allocation.CONVENTIONAL)
    conv_model = LoopModel(conv)
    theta0 = math.radians(0.5)
    # the conventional loop's x1 is Kg_eff theta: rescale so that x1 / KG is the angle
    scale = conv.effective_kg / w.KG

    def conv_field(X: F64) -> F64:
        Y = X.copy()
        Y[:, 0] *= scale
        dY = conv_model.field(Y)
        dY[:, 0] /= scale
        return dY

    conv_x0 = np.array([[w.KG * theta0, 0.0, 0.0]])
    say(f'wang1979: conventional allocation, 10 s (RK4 step {dt:g} s)')
    (conv_sim,) = simulate_paper_model(conv_field, conv_x0, duration=10.0, dt=dt)
    rows.append(
        Row(
            PAPER,
            'switch-on 0.5 deg, integral-first: stable',
            'stable',
            f'converged {paper_sim["converged"]}, {_settles(paper_sim["settle_time_s"])}',
            'matches' if paper_sim['converged'] else 'differs',
            f'RK4 of eqs. (14)-(16) (step {dt:g} s), 1 arcsec band',
        )
    )
    rows.append(
        Row(
            PAPER,
            'switch-on 0.5 deg, conventional allocation: unstable',
            'unstable',
            f'converged {conv_sim["converged"]}, max |theta| '
            f'{conv_sim["max_abs_theta_deg"]:.3g} deg',
            'matches' if not conv_sim['converged'] else 'differs',
            f'amplifier holds the gain (Kg = {w.KG:g}*{conv.effective_kg / w.KG:g} V/rad), '
            'corrections static gain 1',
        )
    )
    rows.append(
        Row(
            PAPER,
            '20 deg/s at switch-on (x2 = 3.5): stable in practice',
            'stable',
            f'converged {fast_sim["converged"]}; V = {vf["P_eq26"]:.2f} (P_eq26), '
            f'{vf["P_printed"]:.2f} (P_printed)',
            'matches' if fast_sim['converged'] else 'differs',
            'outside the certified level yet convergent: the Lyapunov test is only sufficient'
            if fast_sim['converged']
            else 'diverges in the model: the field practice is not reproduced',
        )
    )
    out: dict[str, object] = {
        'eigenvalues': [[float(z.real), float(z.imag)] for z in lam],
        'eigenvalues_printed': [[float(z.real), float(z.imag)] for z in pr],
        'P_eq26': p26.tolist(),
        'P_printed': pp.tolist(),
        'printed_P_check': chk.to_dict(),
        'region': region,
        'switch_on': {
            'x0': list(w.X0_PRINTED),
            'V_P_eq26': v0['P_eq26'],
            'V_P_printed': v0['P_printed'],
            'switching_function': s0,
        },
        'field_practice': {
            'x0': xf[0].tolist(),
            'V_P_eq26': vf['P_eq26'],
            'V_P_printed': vf['P_printed'],
            'simulation': fast_sim,
        },
        'rk4_step_s': dt,
        'simulation': {
            'integral_first': {'theta0_deg': 0.5, **paper_sim},
            'conventional': {'theta0_deg': 0.5, **conv_sim},
        },
    }
    return out, rows
