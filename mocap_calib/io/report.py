"""Reports: one self-contained HTML page per calibration, and the experiments' files.

:func:`write_report` renders a calibration output directory (``calibration.yaml`` +
``errors.json``, and ``report_data.npz`` when a run stored its samples) as
``report.html`` with matplotlib plots (Agg, no display; the PNGs are embedded as base64
and also written to ``report_files/``):

- when the gates failed, first why, per camera, and what to do
  (:func:`~mocap_calib.core.advice.gate_advice`);
- the rig: camera frustums with their names, the three-axis frame and the volume the wand
  covered, in 3D and from above (:mod:`mocap_calib.io.report_figures`);
- per camera a map of the wand reprojection residuals across the image, with the
  coverage (observations per cell) beside it;
- the wand-length error histogram and over time (validation takes, else the calibration
  wand);
- the RMS reprojection error per camera;
- the quality gates passed / failed (value and limit with the digits they need), and the
  tables (errors before / after, validation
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

from mocap_calib.core.advice import Advice, format_number, gate_advice
from mocap_calib.core.error_stats import with_length_unit
from mocap_calib.core.errors import InputError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.frames import WORLD_FRAME_CAMERA
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.metrics import wand_length_errors, wand_reprojection_px
from mocap_calib.core.pipeline import PipelineResult
from mocap_calib.core.samples import WandSamples
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.core.validation import ValidationResult
from mocap_calib.io.atomic import atomic_write_bytes, atomic_write_text
from mocap_calib.io.report_figures import figure as _figure
from mocap_calib.io.report_figures import plot_residual_maps, plot_rig
from mocap_calib.io.report_figures import png as _png
from mocap_calib.io.results import result_summary
from mocap_calib.io.store import store_of
from mocap_calib.io.yamlfiles import load_yaml, read_calibration

__all__ = [
    'REPORT_HTML',
    'REPORT_DATA',
    'REPORT_FILES',
    'ReportData',
    'report_data_from_result',
    'validation_takes',
    'read_report_data',
    'write_report_data',
    'write_report',
    'write_json',
]


REPORT_HTML = 'report.html'
REPORT_DATA = 'report_data.npz'
REPORT_FILES = 'report_files'
_MAX_LAYOUT_POINTS = 1500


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
        world: what the world frame is (``calibration.yaml``'s ``world_frame``
            description; '' = the static object's, the default).
        static_frame: a static object took part in the calibration (False for a
            wand-only rig: the sections that need one say so).
    """

    rig: Rig
    summary: Mapping[str, Any]
    source: str
    wand: WandSamples | None = None
    wand_length_mm: float | None = None
    validation: tuple[_Take, ...] = ()
    frame: StaticObject | None = THREE_AXIS_FRAME
    world: str = ''
    static_frame: bool = True

    @property
    def unit(self) -> str:
        """The capture's length unit, that of the rig and every length shown
        (``errors.json``'s ``unit``, else its ``gates.unit``; mm for older files)."""
        gates = self.summary.get('gates')
        unit = self.summary.get('unit') or (
            gates.get('unit') if isinstance(gates, Mapping) else ''
        )
        return str(unit or 'mm')


def validation_takes(results: Sequence[ValidationResult]) -> tuple[_Take, ...]:
    """The validation takes of a report (name, wand length, signed errors) from their
    :class:`~mocap_calib.core.validation.ValidationResult`."""
    return tuple(
        _Take(v.name, float(v.wand_length_mm), np.asarray(v.errors_mm, dtype=np.float64))
        for v in results
    )


def report_data_from_result(
    result: PipelineResult,
    *,
    wand_length_mm: float | None = None,
    frame: StaticObject | None = THREE_AXIS_FRAME,
    source: str = '',
    world_frame: Mapping[str, Any] | None = None,
) -> ReportData:
    """The report's data from a :class:`~mocap_calib.core.pipeline.PipelineResult`.

    Args:
        result: the run.
        wand_length_mm: the calibration wand; default the frame's detachable wand (as
            ``PipelineConfig`` resolves it).
        frame: the static object (None: none drawn).
        source: title line.
        world_frame: the calibration's ``world_frame`` entry (None: the static
            object's); a camera's frame (a wand-only rig) has no static frame.
    """
    if wand_length_mm is None and frame is not None:
        wand_length_mm = frame.wand_length_mm
    length = wand_length_mm
    takes = validation_takes(result.validation)
    world = dict(world_frame or {})
    return ReportData(
        rig=result.rig,
        summary=result_summary(result),
        source=source or f'{result.method} calibration',
        wand=result.wand,
        wand_length_mm=None if length is None else float(length),
        validation=takes,
        frame=frame,
        world=str(world.get('description', world.get('kind', ''))),
        static_frame=world.get('kind') != WORLD_FRAME_CAMERA,
    )


def write_report_data(out_dir: Path, data: ReportData) -> Path:
    """Write the samples behind a report as ``out_dir/report_data.npz`` (numbers only).

    Keys: ``wand_frame`` (F,), ``wand_uv_px`` (F, 2, C, 2), ``wand_mask`` (F, 2, C),
    ``wand_length_mm`` (), and per validation take i ``val<i>_errors_mm`` (V,) with
    ``val<i>_length_mm`` (); take names in ``val_names`` (a unicode array).

    Stored, not deflated (``np.savez``): the pixels are noisy float64, which zlib shrank by
    ~18 % for ~5 ms of the command's CPU per 4 cameras x 1000 frames
    (``bench/bench_report_data.py``); ``np.load`` reads either.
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
    np.savez(buf, **arrays)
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
    world_entry = meta.get('world_frame') if isinstance(meta, Mapping) else None
    world = ''
    static_frame = True
    if isinstance(world_entry, Mapping):
        world = str(world_entry.get('description', world_entry.get('kind', '')))
        # a wand-only rig (world = a camera's frame) has seen no static object
        if world_entry.get('kind') == WORLD_FRAME_CAMERA:
            frame, static_frame = None, False
    source = f'{summary.get("method", "?")} calibration in {out_dir}'
    npz = out_dir / REPORT_DATA
    if not npz.is_file():
        return ReportData(
            rig, summary, source, frame=frame, world=world, static_frame=static_frame
        )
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
    return ReportData(rig, summary, source, wand, length, takes, frame, world, static_frame)


# --------------------------------------------------------------------------------------
# plots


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


def _length_series(data: ReportData) -> tuple[str, list[tuple[str, Array]]]:
    if data.validation:
        return 'validation', [
            (f'{t.name} ({t.wand_length_mm:g} {data.unit})', t.errors_mm) for t in data.validation
        ]
    if data.wand is not None and data.wand_length_mm is not None:
        err, _ = wand_length_errors(data.rig, data.wand, data.wand_length_mm)
        label = f'calibration wand ({data.wand_length_mm:g} {data.unit})'
        return 'calibration wand', [(label, err)]
    return '', []


def _plot_length_hist(kind: str, series: Sequence[tuple[str, Array]], unit: str) -> bytes:
    fig = _figure(7.0, 3.8)
    ax = fig.add_subplot()
    allv = np.concatenate([s for _, s in series]) if series else np.zeros(0)
    lim = float(np.max(np.abs(allv))) if allv.size else 1.0
    bins = np.linspace(-lim, lim, 41) if lim > 0 else 41
    for label, s in series:
        ax.hist(s, bins=bins, alpha=0.6, label=f'{label}: n={s.size}')
    ax.axvline(0.0, color='k', lw=0.8)
    ax.set_xlabel(f'wand length error ({unit}), measured - true')
    ax.set_ylabel('frames')
    ax.set_title(f'wand-length error, {kind}')
    ax.legend(fontsize=8)
    return _png(fig)


def _plot_length_time(kind: str, series: Sequence[tuple[str, Array]], unit: str) -> bytes:
    fig = _figure(7.0, 3.8)
    ax = fig.add_subplot()
    for label, s in series:
        ax.plot(np.arange(s.size), s, '.', ms=2, label=label)
    ax.axhline(0.0, color='k', lw=0.8)
    ax.set_xlabel('accepted frame (take order)')
    ax.set_ylabel(f'wand length error ({unit})')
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


def _in_unit(stats: object, unit: str) -> object:
    """``errors.json`` statistics with lengths labelled ``unit`` (files written before it
    said the capture's unit label them mm)."""
    if not isinstance(stats, Mapping):
        return stats
    return with_length_unit({k: v for k, v in stats.items() if isinstance(v, Mapping)}, unit)


def _errors_table(data: ReportData) -> str:
    before = _in_unit(data.summary.get('before'), data.unit)
    after = _in_unit(data.summary.get('after'), data.unit)
    static = _in_unit(data.summary.get('static_stage'), data.unit)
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
        [
            'take',
            f'wand ({data.unit})',
            f'mean ({data.unit})',
            'SD',
            'min',
            'max',
            'frames',
            'rejected',
        ],
        rows,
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
        name = str(r.get('name', ''))
        value, limit = format_number(r.get('value')), format_number(r.get('limit'))
        test = f'{value} {">=" if name.startswith("min_") else "<="} {limit}'
        rows.append(
            [
                html.escape(name),
                html.escape(
                    f'take {r["take"]}' if r.get('take') else str(r.get('camera', '')) or 'rig'
                ),
                html.escape(value),
                html.escape(limit),
                html.escape(test),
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
    header = ['gate', 'camera', 'value', 'limit', 'test', 'verdict']
    return head + _html_table(header, rows, classes) + _outliers_html(g, data.unit)


def _world_section(data: ReportData) -> list[str]:
    """The world frame, and for a calibration without a static object what that leaves
    out (the sections that need one say so)."""
    out = []
    if data.world:
        out.append(f'<p>World frame: {html.escape(data.world)}.</p>')
    if not data.static_frame:
        out += [
            '<h2>Static frame</h2>',
            '<p class="note">No static object in this calibration (wand only): no static '
            'frame errors, no static-frame reprojection, no frame in the camera layout; the '
            'wand sets the scale. To put the rig in the frame of a static object seen '
            'later (a similarity: the rig keeps its shape): <code>mocap-calib calibrate '
            '--initial calibration.yaml --static static.csv --out DIR</code>.</p>',
        ]
    return out


def _advice_section(data: ReportData) -> list[str]:
    """Why the calibration failed, per camera, and what to do: the report's first section."""
    advice: tuple[Advice, ...] = gate_advice(
        _gates(data), rig=data.rig, wand=data.wand, unit=data.unit
    )
    if not advice:
        return []
    out = ['<h2 id="why-failed">Why it failed, and what to do</h2>', '<ul class="advice">']
    for a in advice:
        who = html.escape(a.camera or 'rig')
        out.append(
            f'<li><b>{who}</b> ({html.escape(a.gate)}): {html.escape(a.why)}.'
            f'<br>&rarr; {html.escape(a.todo)}.</li>'
        )
    out.append('</ul>')
    return out


def _outliers_html(g: object, unit: str) -> str:
    """The warnings and the worst outlier frames the wand gates left out (``unit``: the
    capture's, of the length errors)."""
    if not isinstance(g, Mapping):
        return ''
    parts = []
    warnings = g.get('warnings') or []
    if warnings:
        items = ''.join(f'<li>{html.escape(str(w))}</li>' for w in warnings)
        parts.append(f'<p>Warnings (not gates):</p><ul>{items}</ul>')
    outliers = g.get('outlier_frames') or []
    if outliers:
        rows = [
            [
                str(o.get('frame')),
                html.escape(str(o.get('reason', ''))),
                _num(o.get('length_error_mm')),
                _num(o.get('reprojection_px')),
            ]
            for o in outliers[:20]
        ]
        n = g.get('outlier_count', len(outliers))
        parts.append(
            f'<p>{n} wand frames left out of the gates as outliers; the worst '
            f'{len(rows)}:</p>'
            + _html_table(
                ['frame', 'why', f'|length error| {unit}', 'worst reprojection px'], rows
            )
        )
    return ''.join(parts)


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
            f'centre ({data.unit})',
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
ul.advice { border-left: 4px solid #b00; padding: 0.5em 1em 0.5em 2em; background: #fff4f4; }
ul.advice li { margin: 0.3em 0; }
"""


# Long: one page assembled in order (data, figures, tables); each figure is a helper already, what
# is left is their layout.
def write_report(
    out_dir: Path,
    result: PipelineResult | None = None,
    *,
    wand_length_mm: float | None = None,
    frame: StaticObject | None = None,
    into: Path | None = None,
    world_frame: Mapping[str, Any] | None = None,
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
        world_frame: with ``result``: the calibration's ``world_frame`` entry (None: the
            static object's frame).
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
                folder, result, wand_length_mm=wand_length_mm, frame=frame, into=folder,
                world_frame=world_frame,
            )  # fmt: skip
        current = store.current()
        return store.root / path.name if current and current.path == folder else path
    if result is not None:
        target = into or (out_dir if result.published else out_dir / 'candidate')
        data = report_data_from_result(
            result,
            wand_length_mm=wand_length_mm,
            frame=frame if frame is not None or world_frame is not None else THREE_AXIS_FRAME,
            source=f'{result.method} calibration in {target}',
            world_frame=world_frame,
        )
        write_report_data(target, data)
    else:
        target = into or out_dir
        data = read_report_data(out_dir)
        if frame is not None:
            data = dataclasses.replace(data, frame=frame)
    plots: list[tuple[str, str, bytes | None, str]] = []
    layout = plot_rig(data.rig, _wand_points(data), data.frame, unit=data.unit)
    plots.append(('camera_layout.png', 'Cameras and capture volume', layout, ''))
    title = 'Reprojection residuals and coverage per camera'
    if data.wand is not None and len(data.wand):
        maps = plot_residual_maps(data.rig, data.wand)
        plots.append(('residual_coverage.png', title, maps, ''))
    else:
        plots.append(
            (
                'residual_coverage.png',
                title,
                None,
                f'The wand samples are not stored ({REPORT_DATA} missing): no maps. '
                'Per-camera coverage fractions are in the gates table.',
            )
        )
    kind, series = _length_series(data)
    if series:
        plots.append(
            (
                'wand_length_hist.png',
                'Wand-length error histogram',
                _plot_length_hist(kind, series, data.unit),
                '',
            )
        )
        plots.append(
            (
                'wand_length_time.png',
                'Wand-length error over time',
                _plot_length_time(kind, series, data.unit),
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
            *_world_section(data),
            *_advice_section(data),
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
