"""Zhang et al. 2001 (Zhang, Yao, Meng 2001): Fig. 2, eq. (11) and the two theorems, reproduced."""

from __future__ import annotations

import math
from collections.abc import Callable

from servo_ros.core import lead
from servo_ros.reproduction.rows import Row, compare

__all__ = ['reproduce']

P = 'zhang2001'


def reproduce(
    *, quick: bool = False, progress: Callable[[str], None] | None = None
) -> tuple[dict[str, object], list[Row]]:
    """Reproduce Zhang et al. 2001; returns the JSON section and the table rows.

    ``quick`` draws fewer random splits for the Theorem 1 check.
    """
    del progress  # one quick step: servo-ros reproduce announces the paper
    rows: list[Row] = []
    fig2 = lead.reproduce_fig2('printed')
    fig2c = lead.reproduce_fig2('cascade')
    rows.append(
        Row(
            P,
            f'Fig. 2(a): optimal n (wm = {lead.FIG2_OMEGA_M_HZ:g} Hz, '
            f'w0 = {lead.FIG2_OMEGA0_HZ:g} Hz, phi0 = {lead.FIG2_PHI0_DEG:g} deg)',
            str(lead.FIG2_N_OPT),
            str(fig2.n_opt),
            'matches' if fig2.n_opt == lead.FIG2_N_OPT else 'differs',
            "eq. (10) as printed (first term: one stage's rise); with the whole cascade's rise "
            f'instead the optimum is n = {fig2c.n_opt}',
        )
    )
    n5 = lead.FIG2_N_OPT
    gain56 = fig2.gain_beyond(n5)
    rows.append(
        Row(
            P,
            f'Fig. 2(b): rise reduction per stage beyond n = {n5}',
            f'< {lead.FIG2_STEP_GAIN_DB:g} dB',
            f'{gain56:.3f} dB ({n5}->{n5 + 1})',
            'matches' if gain56 < lead.FIG2_STEP_GAIN_DB else 'differs',
            'cascade rise A(w0) of identical stages, decrements n -> n+1',
        )
    )
    eq = lead.reproduce_eq11()
    st = eq.stage
    rows.append(
        compare(
            P,
            f'eq. (11): T [s] (phi0 = {lead.EQ11_PHI0_DEG:g} deg, '
            f'wm = {lead.EQ11_OMEGA_M_HZ:g} Hz, n = {lead.EQ11_N})',
            eq.printed_T,
            st.T,
            tol=0.00005,
            why_match='equal to the printed 2 significant figures',
            why_differ='beyond the printed rounding',
        )
    )
    rows.append(
        compare(
            P,
            'eq. (11): aT [s]',
            eq.printed_aT,
            st.aT,
            tol=0.00005,
            why_match='equal to the printed 2 significant figures',
            why_differ=(
                f'a = {st.a:.4f} from Theorem 1 gives aT = {st.aT:.5f} '
                f'(prints as {st.aT:.2g}); the printed stages add only '
                f'{math.degrees(eq.printed_total_phase):.1f} deg at {lead.EQ11_OMEGA_M_HZ:g} Hz, '
                f'not {lead.EQ11_PHI0_DEG:g} deg'
            ),
        )
    )
    rows.append(
        Row(
            P,
            'eq. (11): n from eq. (10) at w = 3 wm',
            str(lead.EQ11_N),
            str(eq.n_from_eq10),
            'matches' if eq.n_from_eq10 == lead.EQ11_N else 'differs',
            'eq. (10) as printed',
        )
    )
    wm = 2.0 * math.pi * 40.0
    t1 = lead.verify_theorem1(
        math.radians(120.0), wm, 3.0 * wm, 5, samples=1000 if quick else 4000, seed=1
    )
    rows.append(
        Row(
            P,
            'Theorem 1: identical stages are optimal',
            'proved',
            (
                f'best of {t1.samples} random splits {t1.best_random_rise_db:.4f} dB >= identical '
                f'{t1.identical_rise_db:.4f} dB; SLSQP lands '
                f'{t1.max_deviation_rad:.1e} rad from phi0/n'
            ),
            'matches' if t1.holds() else 'differs',
            'numerical check against alternatives',
        )
    )
    t2 = lead.verify_theorem2(math.radians(120.0), wm, 3.0 * wm, n_max=12)
    rows.append(
        Row(
            P,
            'Theorem 2: larger n is better',
            'proved',
            f'rise strictly decreasing for n = {t2.n_values[0]}..{t2.n_values[-1]}'
            if t2.strictly_decreasing
            else 'not monotone',
            'matches' if t2.strictly_decreasing else 'differs',
            'identical-stage rise at w0 = 3 wm',
        )
    )
    out: dict[str, object] = {
        'fig2': {
            'n_opt': fig2.n_opt,
            'J': [[n, j] for n, j, _ in fig2.table],
            'rise_db': [[n, a] for n, _, a in fig2.table],
            'n_opt_cascade_variant': fig2c.n_opt,
        },
        'eq11': {
            'n': eq.n_from_eq10,
            'a': st.a,
            'aT': st.aT,
            'T': st.T,
            'printed_aT': eq.printed_aT,
            'printed_T': eq.printed_T,
            'printed_total_phase_deg': math.degrees(eq.printed_total_phase),
        },
        'theorem1': {
            'holds': t1.holds(),
            'identical_db': t1.identical_rise_db,
            'best_random_db': t1.best_random_rise_db,
        },
        'theorem2': {'strictly_decreasing': t2.strictly_decreasing, 'rise_db': list(t2.rise_db)},
    }
    return out, rows
