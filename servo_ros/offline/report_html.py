"""The HTML page of ``servo-ros report``: one file, no scripts, no external resources."""

from __future__ import annotations

import base64
import datetime
import html
from pathlib import Path

import numpy as np

from servo_ros.core.simulate import ARCSEC
from servo_ros.offline.aligned import runs
from servo_ros.offline.report import ReportData
from servo_ros.offline.report_plots import ReportFigure

__all__ = ['CSS', 'escape', 'figure_html', 'img_src', 'key_figures', 'page', 'write_page']

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1400px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0 1em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left;
         vertical-align: top; font-size: 0.92em; }
th { background: #f2f2f2; }
td.pass { background: #dff3df; font-weight: bold; }
td.fail { background: #f8d7d7; font-weight: bold; }
td.skip { background: #eeeeee; color: #555; }
.verdict-pass { color: #1a7f1a; } .verdict-fail { color: #b00020; }
figure { margin: 1em 0 2em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; max-width: 1100px; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def key_figures(d: ReportData) -> list[tuple[str, str]]:
    """``(label, value)`` rows of the summary table."""
    p, a = d.params, d.analysis
    figs = {c.name: c.figures for c in d.checks.checks}
    st = figs.get('settling', {}).get('settle_time_s')
    h = p.sample_period
    rows = [
        ('scenario', d.scenario),
        ('allocation', p.allocation.value),
        ('samples', f'{d.t.size} (h = {h * 1e3:g} ms, {d.t[-1] + h:.4g} s)'),
        ('settle time (1 arcsec)', f'{st:.4f} s' if isinstance(st, float) else 'not settled'),
        ('max |error|', f'{np.max(np.abs(d.error)) / ARCSEC:.4g} arcsec'),
        ('final |error|', f'{abs(d.error[-1]) / ARCSEC:.4g} arcsec'),
    ]
    if d.V is not None:
        vin = d.c_star >= d.V
        enter = f'{d.t[int(np.argmax(vin))]:.4f} s' if vin.any() else 'never'
        rows += [
            (
                'V(0), max V, final V',
                f'{d.V[0]:.4g}, {np.nanmax(d.V):.4g}, {d.V[-1]:.4g}',
            ),
            ('first V <= c*', enter),
        ]
    rows.append(('c* (monitor / recomputed)', f'{d.c_star:.6g} / {d.c_star_recomputed:.6g}'))
    for name, flags in (
        ('amplifier', d.amp_sat),
        ('integral clamp', d.int_sat),
        ('power stage', d.power_sat),
    ):
        if flags is not None:
            k = len(runs(flags))
            rows.append(
                (
                    f'{name} saturated',
                    f'{int(flags.sum())} samples in {k} interval{"" if k == 1 else "s"}',
                )
            )
    rows += [
        ('crossover, phase margin', f'{a.crossover:.4g} rad/s, {a.phase_margin_deg:.3g} deg'),
        (
            'gain margin (upper / reduction)',
            f'{a.gain_margin_db:.3g} dB at {a.phase_crossover_high:.4g} rad/s / '
            f'{a.gain_reduction_margin_db:.3g} dB at {a.phase_crossover_low:.4g} rad/s',
        ),
        ('closed-loop bandwidth (-3 dB)', f'{a.bandwidth:.4g} rad/s'),
        ('alarms', '; '.join(d.alarms) if d.alarms else 'none'),
    ]
    return rows


def escape(x: object) -> str:
    """``str(x)`` escaped for HTML text and attributes."""
    return html.escape(str(x), quote=True)


def img_src(fig: ReportFigure, embed: bool) -> str:
    """The ``src`` of a figure: its file name, or the PNG inline (``embed``)."""
    if embed:
        b64 = base64.b64encode(fig.path.read_bytes()).decode('ascii')
        return f'data:image/png;base64,{b64}'
    return escape(fig.path.name)


def figure_html(f: ReportFigure, embed: bool) -> str:
    """One figure as a heading (its anchor the file stem), the image and its caption."""
    return (
        f'<h2 id="{escape(f.path.stem)}">{escape(f.title)}</h2>\n<figure>\n'
        f'<img src="{img_src(f, embed)}" alt="{escape(f.title)}">\n'
        f'<figcaption>{escape(f.caption)} <code>{escape(f.path.name)}</code></figcaption>\n'
        '</figure>'
    )


def page(d: ReportData, figures: list[ReportFigure], *, embed: bool = False) -> str:
    """The report page as one HTML string (PNGs by relative name, or embedded)."""
    rep = d.checks
    ok = rep.passed
    rows = '\n'.join(
        f'<tr><td>{escape(c.name)}</td><td class="{escape(c.verdict)}">{escape(c.verdict)}</td>'
        f'<td>{escape(c.reason)}</td></tr>'
        for c in rep.checks
    )
    keys = '\n'.join(
        f'<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>' for k, v in key_figures(d)
    )
    toc = ' · '.join(f'<a href="#{escape(f.path.stem)}">{escape(f.title)}</a>' for f in figures)
    figs = '\n'.join(figure_html(f, embed) for f in figures)
    when = datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')
    verdict = (
        '<span class="verdict-pass">PASSED</span>'
        if ok
        else '<span class="verdict-fail">FAILED</span>'
    )
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>servo_ros report: {escape(d.scenario)} ({escape(Path(d.bag).name)})</title>
<style>{CSS}</style>
</head>
<body>
<h1>servo_ros run report: {escape(d.scenario)}</h1>
<p>Bag <code>{escape(d.bag)}</code>, {d.t.size} plant samples from stamp {d.t0_ns} ns.
Offline checks: {verdict}. Generated {escape(when)} by <code>servo-ros report</code>.</p>
<p>{toc}</p>
<h2 id="checks">Check verdicts</h2>
<table class="checks">
<tr><th>check</th><th>verdict</th><th>reason</th></tr>
{rows}
</table>
<h2 id="figures">Key figures</h2>
<table class="figures">
{keys}
</table>
{figs}
</body>
</html>
"""


def write_page(
    d: ReportData, out: Path, figures: list[ReportFigure], *, embed: bool = False
) -> Path:
    """Write ``out/index.html``; returns its path."""
    path = out / 'index.html'
    path.write_text(page(d, figures, embed=embed), encoding='utf-8')
    return path
