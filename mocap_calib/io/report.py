"""Reports: one self-contained HTML page per calibration, and the experiments' files.

:func:`write_report` renders a calibration output directory (``calibration.yaml`` +
``errors.json``, and ``report_data.npz`` when a run stored its samples) as
``report.html`` with matplotlib plots (Agg, no display; the PNGs are embedded as base64
and also written to ``report_files/``):

- the camera layout in 3D with the world (three-axis frame) axes and markers;
- per-camera image coverage heatmaps of the calibration wand observations;
- the wand-length error histogram and over time (validation takes, else the calibration
  wand);
- the RMS reprojection error per camera;
- the quality gates passed / failed, and the tables (errors before / after, validation
  as the paper's Table 3, camera parameters) in text.

Called with a :class:`~mocap_calib.core.pipeline.PipelineResult` (``write_report(out,
result)`` right after :func:`~mocap_calib.io.results.write_result`) it also writes
``report_data.npz`` (wand samples and validation errors: numbers only, no pickles), so
``mocap-calib report DIR`` can render the same page later.

:func:`write_experiments` writes ``experiments.md``, ``experiments.json`` and a
sensitivity-analysis figure for :func:`~mocap_calib.lab.experiments.run_experiments`.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mocap_calib.core.errors import InputError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.metrics import coverage_grid, wand_length_errors, wand_reprojection_px
from mocap_calib.core.pipeline import PipelineResult
from mocap_calib.core.samples import WandSamples
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.io.atomic import atomic_write_bytes, atomic_write_text
from mocap_calib.io.results import result_summary
from mocap_calib.io.store import store_of
from mocap_calib.io.yamlfiles import load_yaml, read_calibration

__all__ = [
    'REPORT_HTML',
    'REPORT_DATA',
    'REPORT_FILES',
    'ReportData',
    'report_data_from_result',
    'read_report_data',
    'write_report_data',
    'write_report',
    'write_json',
]


REPORT_HTML = 'report.html'
REPORT_DATA = 'report_data.npz'
REPORT_FILES = 'report_files'
_COVERAGE_CELLS = (16, 12)
_MAX_LAYOUT_POINTS = 400


@dataclass(frozen=True, slots=True)
class _Take:
    name: str
    wand_length_mm: float
    errors_mm: Array


@dataclass(frozen=True, slots=True)
class ReportData:
    """What a report shows.

    Attributes:
        rig: the calibration.
        summary: the ``errors.json`` mapping (see :func:`~mocap_calib.io.results.result_summary`).
        source: where the calibration came from (title line).
        wand: the calibration wand samples, if stored.
        wand_length_mm: the calibration wand's length, if known.
        validation: per validation take (name, wand length, signed errors in frame order),
            if stored.
        frame: the static object drawn in the layout.
    """

    rig: Rig
    summary: Mapping[str, Any]
    source: str
    wand: WandSamples | None = None
    wand_length_mm: float | None = None
    validation: tuple[_Take, ...] = ()
    frame: StaticObject | None = THREE_AXIS_FRAME


def report_data_from_result(
    result: PipelineResult,
    *,
    wand_length_mm: float | None = None,
    frame: StaticObject = THREE_AXIS_FRAME,
    source: str = '',
) -> ReportData:
    """The report's data from a :class:`~mocap_calib.core.pipeline.PipelineResult`.

    Args:
        result: the run.
        wand_length_mm: the calibration wand; default the frame's detachable wand (as
            ``PipelineConfig`` resolves it).
        frame: the static object.
        source: title line.
    """
    length = wand_length_mm if wand_length_mm is not None else frame.wand_length_mm
    takes = tuple(
        _Take(v.name, float(v.wand_length_mm), np.asarray(v.errors_mm, dtype=np.float64))
        for v in result.validation
    )
    return ReportData(
        rig=result.rig,
        summary=result_summary(result),
        source=source or f'{result.method} calibration',
        wand=result.wand,
        wand_length_mm=None if length is None else float(length),
        validation=takes,
        frame=frame,
    )


def write_report_data(out_dir: Path, data: ReportData) -> Path:
    """Write the samples behind a report as ``out_dir/report_data.npz`` (numbers only).

    Keys: ``wand_frame`` (F,), ``wand_uv_px`` (F, 2, C, 2), ``wand_mask`` (F, 2, C),
    ``wand_length_mm`` (), and per validation take i ``val<i>_errors_mm`` (V,) with
    ``val<i>_length_mm`` (); take names in ``val_names`` (a unicode array).
    """
    arrays: dict[str, Any] = {}
    if data.wand is not None:
        arrays['wand_frame'] = np.asarray(data.wand.frame, dtype=np.int64)
        arrays['wand_uv_px'] = np.asarray(data.wand.uv_px, dtype=np.float64)
        arrays['wand_mask'] = np.asarray(data.wand.mask, dtype=bool)
        arrays['wand_camera_names'] = np.array(data.wand.camera_names, dtype=np.str_)
    if data.wand_length_mm is not None:
        arrays['wand_length_mm'] = np.float64(data.wand_length_mm)
    arrays['val_names'] = np.array([t.name for t in data.validation], dtype=np.str_)
    for i, t in enumerate(data.validation):
        arrays[f'val{i}_errors_mm'] = t.errors_mm
        arrays[f'val{i}_length_mm'] = np.float64(t.wand_length_mm)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path = Path(out_dir) / REPORT_DATA
    atomic_write_bytes(path, buf.getvalue(), keep_previous=False)
    return path


def read_report_data(out_dir: Path) -> ReportData:
    """Read a calibration output directory back (``calibration.yaml``, ``errors.json``,
    and ``report_data.npz`` when present).

    Raises:
        InputError, ConfigError: a missing or malformed file, named.
    """
    out_dir = Path(out_dir)
    cal = out_dir / 'calibration.yaml'
    if not cal.is_file():
        hint = ''
        if (out_dir / 'candidate' / 'calibration.yaml').is_file():
            hint = f' (a run that failed its gates is in {out_dir / "candidate"})'
        raise InputError(f'{out_dir}: no calibration.yaml{hint}')
    rig = read_calibration(cal)
    errors_path = out_dir / 'errors.json'
    try:
        summary = json.loads(errors_path.read_text(encoding='utf-8'))
    except OSError as err:
        raise InputError(f'{errors_path}: cannot read: {err.strerror or err}') from err
    except json.JSONDecodeError as err:
        raise InputError(f'{errors_path}:{err.lineno}: not valid JSON: {err.msg}') from err
    if not isinstance(summary, Mapping):
        raise InputError(f'{errors_path}: expected a JSON object')
    meta = load_yaml(cal)
    prov = meta.get('provenance', {}) if isinstance(meta, Mapping) else {}
    frame_name = prov.get('frame') if isinstance(prov, Mapping) else None
    frame = THREE_AXIS_FRAME if frame_name in (None, THREE_AXIS_FRAME.name) else None
    source = f'{summary.get("method", "?")} calibration in {out_dir}'
    npz = out_dir / REPORT_DATA
    if not npz.is_file():
        return ReportData(rig, summary, source, frame=frame)
    try:
        with np.load(npz, allow_pickle=False) as z:
            wand = None
            if 'wand_uv_px' in z:
                names = tuple(str(n) for n in z['wand_camera_names'])
                if names != rig.names:
                    raise InputError(
                        f'{npz}: cameras {list(names)} differ from {cal}: {list(rig.names)}'
                    )
                wand = WandSamples(names, z['wand_frame'], z['wand_uv_px'], z['wand_mask'])
            length = float(z['wand_length_mm']) if 'wand_length_mm' in z else None
            takes = tuple(
                _Take(str(n), float(z[f'val{i}_length_mm']), np.asarray(z[f'val{i}_errors_mm']))
                for i, n in enumerate(z['val_names'])
            )
    except (OSError, ValueError, KeyError) as err:
        raise InputError(f'{npz}: not a report data file: {err}') from err
    return ReportData(rig, summary, source, wand, length, takes, frame)


# --------------------------------------------------------------------------------------
# plots


def _figure(w_in: float, h_in: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(w_in, h_in), dpi=100, layout='constrained')


def _png(fig: Any) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format='png', metadata={'Software': None})
    return buf.getvalue()


def _wand_points(data: ReportData) -> Array | None:
    if data.wand is None or len(data.wand) == 0:
        return None
    w = data.wand.take(data.wand.valid)
    if len(w) == 0:
        return None
    step = max(1, len(w) // _MAX_LAYOUT_POINTS)
    w = w.take(np.arange(0, len(w), step))
    c = len(data.rig)
    X, ok = triangulate(data.rig.cameras, w.uv_px.reshape(-1, c, 2), w.mask.reshape(-1, c))
    return np.asarray(X[ok])


def _plot_layout(data: ReportData) -> bytes:
    fig = _figure(7.0, 6.0)
    ax = fig.add_subplot(projection='3d')
    centres = np.array([cam.center_w_mm for cam in data.rig.cameras])
    span = float(np.max(np.ptp(np.vstack([centres, np.zeros((1, 3))]), axis=0))) or 1000.0
    axis_len = 0.15 * span
    pts = _wand_points(data)
    if pts is not None and pts.size:
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=2, c='0.6', label='wand markers')
    for k, colour in enumerate(('tab:red', 'tab:green', 'tab:blue')):
        v = np.zeros(3)
        v[k] = axis_len
        ax.plot([0, v[0]], [0, v[1]], [0, v[2]], color=colour, lw=2)
        ax.text(v[0], v[1], v[2], 'XYZ'[k], color=colour)
    if data.frame is not None:
        m = data.frame.markers_w_mm
        ax.scatter(m[:, 0], m[:, 1], m[:, 2], s=12, c='k', label=f'frame {data.frame.name}')
    for cam, c in zip(data.rig.cameras, centres, strict=True):
        z = cam.R_cw[2] * axis_len
        ax.scatter([c[0]], [c[1]], [c[2]], s=30, c='tab:orange')
        ax.plot([c[0], c[0] + z[0]], [c[1], c[1] + z[1]], [c[2], c[2] + z[2]], color='tab:orange')
        ax.text(c[0], c[1], c[2], f' {cam.name}')
    allp = np.vstack([centres, np.zeros((1, 3))] + ([pts] if pts is not None and pts.size else []))
    mid = 0.5 * (allp.min(axis=0) + allp.max(axis=0))
    half = 0.5 * float(np.max(np.ptp(allp, axis=0))) or 1000.0
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_xlabel('X (mm)')
    ax.set_ylabel('Y (mm)')
    ax.set_zlabel('Z (mm)')
    ax.set_title('camera layout (world = the three-axis frame)')
    ax.legend(loc='upper left', fontsize=8)
    return _png(fig)


def _plot_coverage(rig: Rig, wand: WandSamples) -> bytes:
    cams = rig.cameras
    n = len(cams)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig = _figure(3.2 * cols, 2.8 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    for c, cam in enumerate(cams):
        ax = axes[c // cols][c % cols]
        m = wand.mask[:, :, c]
        grid = coverage_grid(wand.uv_px[:, :, c][m], cam.width_px, cam.height_px, _COVERAGE_CELLS)
        im = ax.imshow(
            grid, extent=(0, cam.width_px, cam.height_px, 0), cmap='viridis', aspect='auto'
        )
        frac = float(np.mean(grid > 0))
        ax.set_title(f'{cam.name}: {int(m.sum())} obs, {100 * frac:.0f} % cells', fontsize=9)
        ax.set_xlabel('u (px)', fontsize=8)
        ax.set_ylabel('v (px)', fontsize=8)
        fig.colorbar(im, ax=ax, shrink=0.8)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].set_axis_off()
    fig.suptitle('image coverage of the calibration wand (samples per cell)')
    return _png(fig)


def _length_series(data: ReportData) -> tuple[str, list[tuple[str, Array]]]:
    if data.validation:
        return 'validation', [
            (f'{t.name} ({t.wand_length_mm:g} mm)', t.errors_mm) for t in data.validation
        ]
    if data.wand is not None and data.wand_length_mm is not None:
        err, _ = wand_length_errors(data.rig, data.wand, data.wand_length_mm)
        return 'calibration wand', [(f'calibration wand ({data.wand_length_mm:g} mm)', err)]
    return '', []


def _plot_length_hist(kind: str, series: Sequence[tuple[str, Array]]) -> bytes:
    fig = _figure(7.0, 3.8)
    ax = fig.add_subplot()
    allv = np.concatenate([s for _, s in series]) if series else np.zeros(0)
    lim = float(np.max(np.abs(allv))) if allv.size else 1.0
    bins = np.linspace(-lim, lim, 41) if lim > 0 else 41
    for label, s in series:
        ax.hist(s, bins=bins, alpha=0.6, label=f'{label}: n={s.size}')
    ax.axvline(0.0, color='k', lw=0.8)
    ax.set_xlabel('wand length error (mm), measured - true')
    ax.set_ylabel('frames')
    ax.set_title(f'wand-length error, {kind}')
    ax.legend(fontsize=8)
    return _png(fig)


def _plot_length_time(kind: str, series: Sequence[tuple[str, Array]]) -> bytes:
    fig = _figure(7.0, 3.8)
    ax = fig.add_subplot()
    for label, s in series:
        ax.plot(np.arange(s.size), s, '.', ms=2, label=label)
    ax.axhline(0.0, color='k', lw=0.8)
    ax.set_xlabel('accepted frame (take order)')
    ax.set_ylabel('wand length error (mm)')
    ax.set_title(f'wand-length error over time, {kind}')
    ax.legend(fontsize=8, markerscale=4)
    return _png(fig)


def _reprojection(data: ReportData) -> tuple[list[float], list[Array] | None]:
    """Per camera the RMS reprojection (px) and, with samples, every error."""
    names = data.rig.names
    if data.wand is not None and len(data.wand):
        rep = wand_reprojection_px(data.rig, data.wand)
        per = []
        for c in range(len(names)):
            e = rep[:, :, c]
            per.append(e[np.isfinite(e)])
        return [float(np.sqrt(np.mean(e * e))) if e.size else math.nan for e in per], per
    rms = {
        g.get('camera'): float(g.get('value', math.nan))
        for g in _gates(data)
        if g.get('name') == 'max_reprojection_rms_px'
    }
    return [rms.get(n, math.nan) for n in names], None


def _plot_reprojection(data: ReportData) -> bytes:
    names = list(data.rig.names)
    rms, per = _reprojection(data)
    fig = _figure(max(5.0, 0.8 * len(names) + 2.0), 3.8)
    ax = fig.add_subplot()
    x = np.arange(len(names))
    if per is not None and any(e.size for e in per):
        ax.boxplot(
            [e if e.size else np.zeros(1) for e in per], positions=x, widths=0.5, showfliers=False
        )
    ax.plot(x, rms, 'o', color='tab:red', label='RMS')
    ax.set_xticks(x, names)
    ax.set_ylabel('reprojection error (px)')
    ax.set_title('wand reprojection error per camera')
    ax.set_xlabel('box: quartiles; whiskers: 1.5 IQR')
    ax.legend(fontsize=8)
    return _png(fig)


# --------------------------------------------------------------------------------------
# html


def _gates(data: ReportData) -> list[Mapping[str, Any]]:
    g = data.summary.get('gates')
    if isinstance(g, Mapping) and isinstance(g.get('results'), list):
        return [r for r in g['results'] if isinstance(r, Mapping)]
    return []


def _num(v: Any, digits: int = 3) -> str:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return html.escape(str(v))
    return '-' if math.isnan(f) else f'{f:.{digits}f}'


def _html_table(
    header: Sequence[str], rows: Sequence[Sequence[str]], classes: Sequence[str] | None = None
) -> str:
    out = ['<table><tr>' + ''.join(f'<th>{html.escape(h)}</th>' for h in header) + '</tr>']
    for i, r in enumerate(rows):
        cls = f' class="{classes[i]}"' if classes and classes[i] else ''
        out.append(f'<tr{cls}>' + ''.join(f'<td>{c}</td>' for c in r) + '</tr>')
    out.append('</table>')
    return '\n'.join(out)


def _errors_table(data: ReportData) -> str:
    before = data.summary.get('before')
    after = data.summary.get('after')
    static = data.summary.get('static_stage')
    if isinstance(after, Mapping):
        rows = []
        for term, a in after.items():
            b = before.get(term, {}) if isinstance(before, Mapping) else {}
            rows.append(
                [
                    html.escape(term),
                    html.escape(str(a.get('unit', ''))),
                    _num(b.get('mean')),
                    _num(a.get('mean')),
                    _num(a.get('sd')),
                    _num(a.get('min')),
                    _num(a.get('max')),
                    str(a.get('count', a.get('n', ''))),  # 'n' in errors.json before 0.1
                ]
            )
        return _html_table(
            ['term', 'unit', 'mean before', 'mean after', 'SD', 'min', 'max', 'n'], rows
        )
    if isinstance(static, Mapping):
        rows = [
            [
                html.escape(k),
                html.escape(str(v.get('unit', ''))),
                _num(v.get('mean')),
                _num(v.get('sd')),
                _num(v.get('min')),
                _num(v.get('max')),
            ]
            for k, v in static.items()
            if isinstance(v, Mapping)
        ]
        return _html_table(['term', 'unit', 'mean', 'SD', 'min', 'max'], rows)
    return '<p>no error statistics in errors.json</p>'


def _validation_table(data: ReportData) -> str:
    vals = data.summary.get('validation')
    if not isinstance(vals, list) or not vals:
        return '<p>no validation take in this run.</p>'
    rows = []
    for v in vals:
        if not isinstance(v, Mapping):
            continue
        frames = int(v.get('frames', 0))
        rej = int(v.get('rejected_frames', 0))
        rows.append(
            [
                html.escape(str(v.get('name', ''))),
                _num(v.get('wand_length_mm'), 1),
                _num(v.get('mean_mm')),
                _num(v.get('sd_mm')),
                _num(v.get('min_mm')),
                _num(v.get('max_mm')),
                str(frames),
                f'{rej} ({_pct(rej, frames)})',
            ]
        )
    return _html_table(
        ['take', 'wand (mm)', 'mean (mm)', 'SD', 'min', 'max', 'frames', 'rejected'], rows
    )


def _pct(part: int, whole: int) -> str:
    return f'{100.0 * part / whole:.1f} %' if whole else 'n/a'


def _gates_table(data: ReportData) -> str:
    g = data.summary.get('gates')
    results = _gates(data)
    if not results:
        return '<p>no quality gates (a static-only calibration).</p>'
    rows = []
    classes = []
    for r in results:
        ok = bool(r.get('passed'))
        rows.append(
            [
                html.escape(str(r.get('name', ''))),
                html.escape(str(r.get('camera', '')) or 'rig'),
                _num(r.get('value')),
                _num(r.get('limit')),
                'passed' if ok else 'FAILED',
            ]
        )
        classes.append('pass' if ok else 'fail')
    head = ''
    if isinstance(g, Mapping):
        head = (
            f'<p class="{"pass" if g.get("passed") else "fail"}">'
            f'{html.escape(str(g.get("summary", "")))}</p>'
        )
    return head + _html_table(['gate', 'camera', 'value', 'limit', 'verdict'], rows, classes)


def _cameras_table(data: ReportData) -> str:
    rows = []
    for cam in data.rig.cameras:
        K, d, c = cam.K, cam.dist, cam.center_w_mm
        rows.append(
            [
                html.escape(cam.name),
                f'{cam.width_px}x{cam.height_px}',
                _num(K[0, 0], 2),
                _num(K[1, 1], 2),
                _num(K[0, 1], 2),
                _num(K[0, 2], 2),
                _num(K[1, 2], 2),
            ]
            + [_num(v, 5) for v in d]
            + [f'({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f})']
        )
    return _html_table(
        [
            'camera',
            'size',
            'fx',
            'fy',
            's',
            'u0',
            'v0',
            'k1',
            'k2',
            'p1',
            'p2',
            'k3',
            'centre (mm)',
        ],
        rows,
    )


_CSS = """
body { font-family: sans-serif; margin: 2em; max-width: 1100px; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 2px 8px; text-align: right; }
th { background: #eee; }
td:first-child { text-align: left; }
tr.fail td, p.fail { color: #b00; font-weight: bold; }
tr.pass td:last-child, p.pass { color: #070; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.5em 0; }
.note { color: #666; }
"""


def write_report(
    out_dir: Path,
    result: PipelineResult | None = None,
    *,
    wand_length_mm: float | None = None,
    frame: StaticObject | None = None,
    into: Path | None = None,
) -> Path:
    """Write ``report.html`` (and its PNGs in ``report_files/``) for a calibration.

    Args:
        out_dir: the calibration output directory. With ``result``, the report goes
            where :func:`~mocap_calib.io.results.write_result` put the run (``out_dir``, or
            ``out_dir/candidate`` when the gates failed) and ``report_data.npz`` is written
            beside it; without, ``out_dir`` is read (``calibration.yaml``, ``errors.json``,
            ``report_data.npz`` if present).
        result: a :class:`~mocap_calib.core.pipeline.PipelineResult`, or None.
        wand_length_mm: with ``result``: the calibration wand (default: the frame's).
        frame: the static object drawn in the layout. Default: the paper's frame with
            ``result``; read from ``out_dir``, the paper's when its provenance names it
            (another frame's geometry is not stored there: ``mocap-calib report --frame``).
        into: the folder to write in (a generation being staged,
            :func:`~mocap_calib.io.results.publish_result`). Without it, a report into a
            calibration store (or one of its history generations) goes into that
            generation (the store's lock held), never over the store's links.

    Returns:
        The path of ``report.html``.

    Raises:
        InputError, ConfigError: missing or malformed files (named), or an unwritable
            directory.
    """
    out_dir = Path(out_dir)
    owner = store_of(out_dir) if into is None else None
    if owner is not None and (result is None or result.published):
        store, generation = owner  # a store, or one of its generations: drawn into it
        with store.amend(generation) as folder:
            if folder is None:
                raise InputError(f'{out_dir}: no published calibration to report on')
            path = write_report(
                folder, result, wand_length_mm=wand_length_mm, frame=frame, into=folder
            )
        current = store.current()
        return store.root / path.name if current and current.path == folder else path
    if result is not None:
        target = into or (out_dir if result.published else out_dir / 'candidate')
        data = report_data_from_result(
            result,
            wand_length_mm=wand_length_mm,
            frame=frame if frame is not None else THREE_AXIS_FRAME,
            source=f'{result.method} calibration in {target}',
        )
        write_report_data(target, data)
    else:
        target = into or out_dir
        data = read_report_data(out_dir)
        if frame is not None:
            data = dataclasses.replace(data, frame=frame)
    plots: list[tuple[str, str, bytes | None, str]] = []
    plots.append(('camera_layout.png', 'Camera layout', _plot_layout(data), ''))
    if data.wand is not None and len(data.wand):
        plots.append(('coverage.png', 'Image coverage', _plot_coverage(data.rig, data.wand), ''))
    else:
        plots.append(
            (
                'coverage.png',
                'Image coverage',
                None,
                f'The wand samples are not stored ({REPORT_DATA} missing): no heatmaps. '
                'Per-camera coverage fractions are in the gates table.',
            )
        )
    kind, series = _length_series(data)
    if series:
        plots.append(
            (
                'wand_length_hist.png',
                'Wand-length error histogram',
                _plot_length_hist(kind, series),
                '',
            )
        )
        plots.append(
            (
                'wand_length_time.png',
                'Wand-length error over time',
                _plot_length_time(kind, series),
                '',
            )
        )
    else:
        msg = f'No wand-length errors stored ({REPORT_DATA} missing); see the tables.'
        plots.append(('wand_length_hist.png', 'Wand-length error histogram', None, msg))
        plots.append(('wand_length_time.png', 'Wand-length error over time', None, msg))
    rms, _ = _reprojection(data)
    if any(not math.isnan(v) for v in rms):
        plots.append(
            ('reprojection.png', 'Reprojection error per camera', _plot_reprojection(data), '')
        )
    else:
        plots.append(
            (
                'reprojection.png',
                'Reprojection error per camera',
                None,
                'No wand reprojection figures (static-only calibration).',
            )
        )
    files = target / REPORT_FILES
    sections = []
    for name, title, png, note in plots:
        sections.append(f'<h2>{html.escape(title)}</h2>')
        if png is None:
            sections.append(f'<p class="note">{html.escape(note)}</p>')
            continue
        atomic_write_bytes(files / name, png, keep_previous=False)
        b64 = base64.b64encode(png).decode('ascii')
        sections.append(f'<img alt="{html.escape(title)}" src="data:image/png;base64,{b64}">')
    gates = data.summary.get('gates')
    verdict = ''
    if isinstance(gates, Mapping):
        verdict = 'quality gates passed' if gates.get('passed') else 'quality gates FAILED'
    title = f'mocap_calib report: {data.source}'
    page = '\n'.join(
        [
            '<!DOCTYPE html>',
            '<html lang="en"><head><meta charset="utf-8">',
            f'<title>{html.escape(title)}</title>',
            f'<style>{_CSS}</style></head><body>',
            f'<h1>{html.escape(title)}</h1>',
            f'<p>{len(data.rig)} cameras; method '
            f'{html.escape(str(data.summary.get("method", "?")))}'
            f'{"; " + verdict if verdict else ""}.</p>',
            '<h2>Quality gates</h2>',
            _gates_table(data),
            '<h2>Errors on the calibration data (paper Table 1 / S2)</h2>',
            _errors_table(data),
            '<h2>Validation (paper Table 3)</h2>',
            _validation_table(data),
            '<h2>Cameras</h2>',
            _cameras_table(data),
            *sections,
            '</body></html>',
        ]
    )
    path = target / REPORT_HTML
    atomic_write_text(path, page + '\n', keep_previous=False)
    return path


def write_json(path: Path, data: Mapping[str, Any]) -> Path:
    """Write a mapping as indented JSON atomically (NaN written as null).

    Raises:
        InputError: the file cannot be written (named).
    """
    path = Path(path)
    atomic_write_text(path, json.dumps(_jsonable(data), indent=2) + '\n', keep_previous=False)
    return path


def _jsonable(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return None if math.isnan(f) or math.isinf(f) else f
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v
