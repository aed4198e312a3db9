"""Text (Markdown) tables of the experiments' results beside the paper's figures."""

from __future__ import annotations

import math
from collections.abc import Sequence

from mocap_calib.core.error_stats import ErrorStats
from mocap_calib.lab.experiment_results import _PARAMS, ExperimentResults
from mocap_calib.lab.experiments import _stat
from mocap_calib.lab.paper_tables import (
    _STATS,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLE3,
    PAPER_TABLE3_ANOVA,
    PAPER_TABLE3_POSTHOC,
    PAPER_TABLE_S2,
    TABLE3_METHODS,
    _Stat4,
)

__all__ = ['format_experiments']


# --------------------------------------------------------------------------------------
# text / markdown


def _f(v: float | None, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return '-'
    return f'{v:.{digits}f}'


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    out = [
        '| ' + ' | '.join(str(h).ljust(w) for h, w in zip(header, widths, strict=True)) + ' |',
        '|' + '|'.join('-' * (w + 2) for w in widths) + '|',
    ]
    for r in rows:
        out.append(
            '| ' + ' | '.join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) + ' |'
        )
    return out


def _table1_text(res: ExperimentResults) -> list[str]:
    header = ['', 'who'] + [
        f'{r.method} {g}' for r in res.table1 for g in ('static', 'dynamic', 'total')
    ]
    rows = []
    for k, stat in enumerate(_STATS):
        ours = [stat.replace('sd', 'SD') + ' (mm)', 'ours']
        paper = ['', 'paper']
        for r in res.table1:
            for g in ('static', 'dynamic', 'total'):
                ours.append(_f(_stat(getattr(r.errors, g), stat)))
                p = PAPER_TABLE1.get(r.method, {}).get(g)
                paper.append(_f(p[k]) if p else '-')
        rows += [ours, paper]
    lines = ['## Table 1: optimisers on the calibration data (first trial)', '']
    lines += _table(header, rows)
    lines.append('')
    lines.append(
        'optimiser: '
        + '; '.join(
            f'{r.method} {r.status} ({r.iterations} it, {r.time_s:.1f} s)' for r in res.table1[1:]
        )
    )
    b, a = res.table_s2
    lines += ['', '### Table S2: AIRLS, every term before -> after (mean)', '']
    s2 = [
        ('3D coordinate (eq. 10), mm', b.three_d, a.three_d, 'three_d_mm'),
        ('distance (eq. 11), mm', b.distance, a.distance, 'distance_mm'),
        ('angle (eq. 12), deg (paper: "mm")', b.angle, a.angle, 'angle'),
        (
            'reprojection (eq. 14), px (paper: "mm")',
            b.static_reprojection,
            a.static_reprojection,
            'static_reprojection',
        ),
        ('wand length (eq. 15), mm', b.dynamic, a.dynamic, 'wand_length_mm'),
    ]
    rows = []
    for label, sb, sa, key in s2:
        pb, pa = PAPER_TABLE_S2[key]
        rows.append([label, f'{_f(sb.mean, 3)} -> {_f(sa.mean, 3)}', f'{_f(pb)} -> {_f(pa)}'])
    lines += _table(['term', 'ours', 'paper'], rows)
    return lines


def _table2_text(res: ExperimentResults) -> list[str]:
    lines = [
        '## Table 2: camera parameters before (DLT) / after (AIRLS) / truth (first trial)',
        '',
    ]
    header = ['param'] + [
        f'{c.name} {w}' for c in res.table2 for w in ('before', 'after', 'truth')
    ]
    rows = []
    for p in _PARAMS:
        digits = 6 if p[0] in 'kp' else 4 if p[0] == 'r' else 2
        rows.append(
            [p]
            + [
                _f(getattr(c, w)[p], digits)
                for c in res.table2
                for w in ('before', 'after', 'truth')
            ]
        )
    rows.append(
        ['centre err mm']
        + [x for c in res.table2 for x in (_f(c.center_error_mm[0]), _f(c.center_error_mm[1]), '')]
    )
    rows.append(
        ['rot err deg']
        + [
            x
            for c in res.table2
            for x in (_f(c.rotation_error_deg[0], 3), _f(c.rotation_error_deg[1], 3), '')
        ]
    )
    lines += _table(header, rows)
    lines += [
        '',
        "The paper's Table 2 (its own 4 cameras; for scale only), camera 1..4 before / after:",
        '',
    ]
    rows = [
        [k] + [_f(v, 4 if k[0] == 'r' else 2) for v in vals] for k, vals in PAPER_TABLE2.items()
    ]
    lines += _table(
        ['param'] + [f'cam{i // 2 + 1} {"before" if i % 2 == 0 else "after"}' for i in range(8)],
        rows,
    )
    return lines


def _table3_text(res: ExperimentResults) -> list[str]:
    lines = [
        f'## Table 3: validation wands, {res.config.trials} trials '
        f'(seeds {", ".join(str(s) for s in res.config.seeds)})',
        '',
    ]
    lines += [f'{lab} = {m}: {what}' for m, lab, what in TABLE3_METHODS]
    lines.append(
        'true rig: the validation takes triangulated with the simulated truth (the '
        'noise floor of the data); ANOVA and Tukey HSD at p < '
        f'{res.config.alpha:g} over the trials, "," = not significant; the paper\'s '
        'p = 0.00 (two decimals) is shown as p < 0.005'
    )
    for w in res.table3:
        paper = PAPER_TABLE3.get(w.wand_length_mm)
        lines += [
            '',
            f'### {w.wand_length_mm:g} mm wand (|length error|, mm; mean +- SD over trials)',
            '',
        ]
        header = (
            ['stat', 'who']
            + [lab for _, lab, _ in TABLE3_METHODS]
            + ['ANOVA', 'post-hoc', 'true rig (floor)']
        )
        rows = []
        for r in w.rows:
            rows.append(
                [r.stat.replace('sd', 'SD'), 'ours']
                + [c.summary.format() for c in r.cells]
                + [r.anova.format(), r.order, r.floor.format()]
            )
            if paper is not None:
                pc = [
                    f'{paper[m][r.stat][0]:.2f} +- {paper[m][r.stat][1]:.2f}'
                    for m, _, _ in TABLE3_METHODS
                ]
                fa, pa = PAPER_TABLE3_ANOVA[w.wand_length_mm][r.stat]
                rows.append(
                    ['', 'paper']
                    + pc
                    + [
                        f'F = {fa:.2f}, {_paper_p(pa)}',
                        PAPER_TABLE3_POSTHOC[w.wand_length_mm][r.stat],
                        '-',
                    ]
                )
        lines += _table(header, rows)
        rej = [
            f'{m} {sum(r for (mm, _), (_, r) in w.frames.items() if mm == m)}'
            f'/{sum(f for (mm, _), (f, _) in w.frames.items() if mm == m)}'
            for m, _, _ in TABLE3_METHODS
        ]
        lines += ['', 'rejected validation frames: ' + ', '.join(rej)]
    return lines


def _sensitivity_text(res: ExperimentResults) -> list[str]:
    if not res.sensitivity:
        return []
    lines = [
        '## Figure 4 (with the dynamic term) / Figure S1 (without): sensitivity analysis '
        '(first trial, AIRLS)',
        '',
        'static / dynamic / total error, mm: mean, SD, min, max; "aligned": the static '
        'mean after fixing the gauge the cost leaves free; paper figures where section '
        '3.1 quotes them',
        '',
    ]
    header = ['cost', 'who', 'static', 'dynamic', 'total', 'aligned static', 'status']
    rows = []

    def four(s: ErrorStats | _Stat4 | None) -> str:
        if s is None:
            return '-'
        v = (s.mean, s.sd, s.min, s.max) if isinstance(s, ErrorStats) else s
        return ' / '.join(_f(x) for x in v)

    for r in res.sensitivity:
        rows.append(
            [
                r.label,
                'ours',
                four(r.errors.static),
                four(r.errors.dynamic),
                four(r.errors.total),
                _f(r.static_aligned.mean),
                f'{r.status} ({r.iterations} it)',
            ]
        )
        p = r.paper()
        if p is not None:
            rows.append(
                [
                    '',
                    'paper',
                    four(p.get('static')),
                    four(p.get('dynamic')),
                    four(p.get('total')),
                    '',
                    '',
                ]
            )
    lines += _table(header, rows)
    return lines


def format_experiments(res: ExperimentResults) -> str:
    """All tables as markdown (readable as text), ours beside the paper's figures."""
    c = res.config
    head = [
        "# The paper's experiments on simulated rigs (mocap_calib)",
        '',
        f'preset {c.preset}, seeds {", ".join(str(s) for s in c.seeds)} '
        f'(named seed {c.seed}), {c.static_frames} static / {c.wand_frames} wand / '
        f'{c.validation_frames} validation frames per take, noise {c.noise_px} px, dropout '
        f'{c.dropout}, ghosts {c.ghost_rate}/camera-frame; {res.time_s:.1f} s.',
        '"paper" rows: figures typed in from Yuhai et al., Photonics 2024, 11, 867 (real '
        '4-camera rig; ours is simulated, so only orders of magnitude and rankings compare).',
    ]
    if c.quick:
        head.append(
            'QUICK configuration (few frames, 2 trials, capped iterations): a smoke '
            'test, not a result.'
        )
    parts = [head, _table1_text(res), _table2_text(res), _table3_text(res), _sensitivity_text(res)]
    return '\n\n'.join('\n'.join(p) for p in parts if p) + '\n'


def _paper_p(p: float) -> str:
    """A p-value the paper printed to two decimals: ``0.00`` is ``p < 0.005``."""
    return 'p < 0.005' if p < 0.005 else f'p = {p:.2f}'
