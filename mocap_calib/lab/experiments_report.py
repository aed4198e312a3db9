"""The experiments' figure (sensitivity analysis) and their Markdown/JSON files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocap_calib.io.atomic import atomic_write_bytes, atomic_write_text
from mocap_calib.io.report import _figure, _png, write_json
from mocap_calib.lab.experiment_results import ExperimentResults
from mocap_calib.lab.experiments_text import format_experiments

__all__ = ['write_experiments']


def _plot_sensitivity(results: ExperimentResults) -> bytes | None:
    from matplotlib.ticker import NullFormatter

    rows = list(results.sensitivity)
    if not rows:
        return None
    fig = _figure(10.0, 1.2 + 0.28 * len(rows))
    axes = fig.subplots(1, 3, sharey=True)
    labels = [r.label for r in rows]
    y = np.arange(len(rows))
    for ax, group, title in zip(
        axes,
        ('static', 'dynamic', 'total'),
        ('(a) static', '(b) dynamic', '(c) total'),
        strict=True,
    ):
        s = [getattr(r.errors, group) for r in rows]
        ax.barh(
            y,
            [x.mean for x in s],
            xerr=[[0.0] * len(s), [x.sd for x in s]],
            color='tab:blue',
            alpha=0.8,
            label='ours (mean, + SD)',
        )
        px, py = [], []
        for i, r in enumerate(rows):
            p = (r.paper() or {}).get(group)
            if p is not None and p[0] is not None:
                px.append(p[0])
                py.append(i)
        if py:
            ax.plot(px, py, 'D', color='tab:red', label='paper (mean)')
        ax.set_xscale('log')
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(f'{title} error (mm)')
        ax.legend(fontsize=7)
    axes[0].set_yticks(y, labels, fontsize=7)
    axes[0].invert_yaxis()
    fig.suptitle('sensitivity analysis (Figure 4 with / Figure S1 without the dynamic term)')
    return _png(fig)


def write_experiments(out_dir: Path, results: ExperimentResults) -> dict[str, Path]:
    """Write ``experiments.md``, ``experiments.json`` and ``sensitivity.png``.

    Args:
        out_dir: output directory (created).
        results: an :class:`~mocap_calib.lab.experiment_results.ExperimentResults`.

    Returns:
        ``{'markdown': ..., 'json': ..., 'figure': ...}`` (no figure without a
        sensitivity analysis).
    """
    out_dir = Path(out_dir)
    out: dict[str, Path] = {}
    png = _plot_sensitivity(results)
    text = format_experiments(results)
    if png is not None:
        atomic_write_bytes(out_dir / 'sensitivity.png', png, keep_previous=False)
        out['figure'] = out_dir / 'sensitivity.png'
        text += '\n![sensitivity analysis](sensitivity.png)\n'
    md = out_dir / 'experiments.md'
    atomic_write_text(md, text, keep_previous=False)
    out['markdown'] = md
    out['json'] = write_json(out_dir / 'experiments.json', results.as_dict())
    return out
