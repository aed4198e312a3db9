"""What to do when a calibration fails its quality gates, per camera, in words.

The gates (:mod:`mocap_calib.core.gates`) say *that* a figure is out of bounds; an
operator standing in the volume needs *what to change*: wave where a camera has not seen
the wand, check the wand length, look for a camera that moved. :func:`gate_advice` turns
the failed gates of a run (the ``results`` of ``errors.json``'s ``gates``, or
:class:`~mocap_calib.core.gates.GateResult` values) into one :class:`Advice` per failure,
ordered as the rig (rig-wide gates first), and, given the wand samples, names the parts of
a camera's image the wand never reached (a 3 x 3 split of the image: ``top-left`` ...
``bottom-right``).

:func:`format_number` prints a gate's value and limit with the digits they need
(``9.42e-06 <= 0.0001``, not ``0.000 <= 0.000``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.metrics import coverage_grid
from mocap_calib.core.samples import WandSamples
from mocap_calib.core.units import LENGTH_UNITS_MM

__all__ = [
    'Advice',
    'gate_advice',
    'format_number',
    'image_regions',
    'describe_regions',
    'wand_length_hint',
    'REGION_NAMES',
    'WAND_LENGTH_SUSPECT',
]

REGION_NAMES: tuple[tuple[str, ...], ...] = (
    ('top-left', 'top', 'top-right'),
    ('left', 'centre', 'right'),
    ('bottom-left', 'bottom', 'bottom-right'),
)
"""The 3 x 3 parts of an image (rows top to bottom, columns left to right)."""

WAND_LENGTH_SUSPECT = 0.02
"""A validation wand measured this far (relative, median) from its given length has, most
likely, the wrong length given: a calibration good enough to pass its gates measures a
390 mm wand to about 0.1 % (0.5 mm)."""

_SPARSE_FRACTION = 0.02
"""A part of the image with fewer than this fraction of a camera's wand observations
counts as not reached (besides the empty ones)."""


@dataclass(frozen=True, slots=True)
class Advice:
    """Why one gate failed and what the operator can do about it.

    Attributes:
        gate: the gate's name (a :class:`~mocap_calib.core.gates.GateConfig` field).
        camera: the camera, or ``''`` for a rig-wide gate.
        why: the failure in words, with the value and the limit.
        todo: what to change before calibrating again.
    """

    gate: str
    camera: str
    why: str
    todo: str


def format_number(value: object) -> str:
    """A gate value or limit with the digits it needs.

    Integers print whole (``1914``), values from 0.01 to 1e4 with 4 significant digits
    (``0.1719``, ``3.786``), smaller and larger ones with 3 (``0.00666``, ``9.42e-06``).
    A value that is not a number prints as given; NaN as ``-``.
    """
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(v):
        return '-'
    if math.isinf(v):
        return 'inf' if v > 0 else '-inf'
    if v == round(v) and abs(v) < 1e6:
        return str(int(round(v)))
    a = abs(v)
    if 0.01 <= a < 1e4:
        return f'{v:.4g}'
    return f'{v:.3g}'


def image_regions(uv_px: Array, width_px: int, height_px: int) -> tuple[tuple[str, int], ...]:
    """The parts of an image the wand reached least, fewest observations first.

    Args:
        uv_px: (N, 2) wand observations of one camera, px.
        width_px, height_px: its image size.

    Returns:
        ``(name, count)`` of the parts with no observation or fewer than 2 % of them; when
        every part has more, the two least visited.
    """
    grid = coverage_grid(
        np.asarray(uv_px, dtype=np.float64).reshape(-1, 2), width_px, height_px, (3, 3)
    )
    total = float(grid.sum())
    order = sorted(
        ((REGION_NAMES[r][c], int(grid[r, c])) for r in range(3) for c in range(3)),
        key=lambda rc: rc[1],
    )
    sparse = [rc for rc in order if rc[1] == 0 or rc[1] < _SPARSE_FRACTION * total]
    return tuple(sparse if sparse else order[:2])


_CORNERS = ('top-left', 'top-right', 'bottom-left', 'bottom-right')


def describe_regions(names: Sequence[str]) -> str:
    """Parts of an image in words, in reading order; the four corners together as
    ``corners`` (``['left', 'top-left', ...]`` -> ``'corners, top and left'``)."""
    order = [n for row in REGION_NAMES for n in row]
    parts = sorted(set(names), key=order.index)
    if all(c in parts for c in _CORNERS):
        parts = ['corners'] + [n for n in parts if n not in _CORNERS]
    return _join(parts)


def _join(words: Sequence[str]) -> str:
    if len(words) <= 1:
        return ''.join(words)
    return ', '.join(words[:-1]) + ' and ' + words[-1]


def _field(r: object, key: str) -> object:
    if isinstance(r, Mapping):
        return r.get(key)
    return getattr(r, key, None)


def _advise(
    gate: str, cam: str, value: float, limit: float, regions: str, unit: str
) -> tuple[str, str]:
    v, lim = format_number(value), format_number(limit)
    who = cam or 'the rig'
    if gate == 'min_coverage':
        why = f'the wand reached {100 * value:.0f} % of its image cells, need {100 * limit:.0f} %'
        where = regions or f"across the whole of {cam}'s image, corners included"
        return why, f'wave the wand {where}, then calibrate again'
    if gate == 'min_samples_per_camera':
        if value <= 0:
            return (
                'no wand observation at all',
                f'check that {cam} is running and publishes /mocap/{cam}/markers, and that '
                'it looks into the volume where the wand is waved',
            )
        return (
            f'{v} wand marker observations, need {lim}',
            f'wave the wand where {cam} sees it (nearer the middle of its view) or collect '
            'more wand frames (a higher target)',
        )
    if gate == 'max_reprojection_rms_px':
        return (
            f'wand reprojection RMS {v} px, limit {lim} px',
            f"look at {cam}'s residual map: large only at the edges = lens distortion the "
            'model does not follow (free k3 or the tangential terms in the camera model); '
            f'large everywhere = {cam} moved during the take, or reflections gave false '
            'markers: fix that and wave again',
        )
    if gate == 'max_static_reprojection_px':
        return (
            f'the static frame reprojects with {v} px RMS, limit {lim} px',
            f'{cam} probably moved between the static frame and the wanding (bumped), or '
            'a reflection was taken for a frame marker: fix the camera, put the frame back '
            'in view and calibrate from the start',
        )
    if gate in ('max_wand_scale_error', 'max_frame_scale_error', 'max_wand_bias_mm'):
        what = {
            'max_wand_scale_error': f'before refinement the wand measures {100 * value:.2g} % '
            f'off the given length (limit {100 * limit:.2g} %)',
            'max_frame_scale_error': f'the refined rig sizes the static frame {v} off its true '
            f'size (limit {lim})',
            'max_wand_bias_mm': f'the wand length is off by {v} {unit} on average '
            f'(limit {lim} {unit})',
        }[gate]
        return (
            what,
            'check the wand length given (--wand-length / wand_length_mm) against the '
            f'wand actually waved, to {format_number(0.1 / LENGTH_UNITS_MM[unit])} {unit}, and '
            'the frame file (config/three_axis_frame.yaml)',
        )
    if gate in ('max_wand_sd_mm', 'max_wand_max_mm'):
        what = 'SD' if gate == 'max_wand_sd_mm' else 'largest error'
        return (
            f'wand length {what} {v} {unit}, limit {lim} {unit}',
            'false or swapped markers: cover reflections in the volume, check the wand for '
            'loose or dirty markers, wave more slowly (motion blur); the error-over-time '
            'plot shows when it happened',
        )
    return (
        f'{gate} of {who}: {v} against the limit {lim}',
        f'see gates.{gate} in the calibrator parameters (GateConfig)',
    )


def _frame_offset_advice(cam: str, value: float, limit: float, note: str) -> tuple[str, str]:
    why = (
        f"the static frame's markers in view lie {format_number(value)} px off where the "
        f'static take saw them (limit {format_number(limit)} px)'
    )
    if note:  # one camera alone (pipeline.camera_alone_moved)
        return why + f', in {cam} only', note[0].upper() + note[1:]
    return why, (
        'the static frame was moved between the static and the wand take (or every camera '
        'was): put the frame back and calibrate again from the static take'
    )


def gate_advice(
    results: Sequence[object],
    *,
    rig: Rig | None = None,
    wand: WandSamples | None = None,
    unit: str = 'mm',
) -> tuple[Advice, ...]:
    """One :class:`Advice` per failed gate: rig-wide gates first, then the cameras in rig
    order.

    Args:
        results: gate results, as mappings (``name``, ``camera``, ``value``, ``limit``,
            ``passed``: ``errors.json``) or objects with those attributes.
        rig: the calibrated rig; with ``wand``, a failed coverage gate names the parts of
            the image the wand did not reach.
        wand: the calibration wand samples.
        unit: the capture's length unit, that of the ``*_mm`` gates' figures
            (``errors.json`` ``gates.unit``).

    Returns:
        The advice, empty when every gate passed.
    """
    names = rig.names if rig is not None else ()
    failed = [r for r in results if not bool(_field(r, 'passed'))]

    def rank(r: object) -> tuple[int, int]:
        cam = str(_field(r, 'camera') or '')
        if not cam:
            return (0, 0)
        return (1, names.index(cam) if cam in names else len(names))

    out = []
    for r in sorted(failed, key=rank):
        gate = str(_field(r, 'name') or '?')
        cam = str(_field(r, 'camera') or '')
        value = _float(_field(r, 'value'))
        limit = _float(_field(r, 'limit'))
        regions = ''
        if gate == 'min_coverage' and rig is not None and wand is not None and cam in names:
            c = names.index(cam)
            camera = rig.cameras[c]
            m = wand.mask[:, :, c]
            parts = image_regions(wand.uv_px[:, :, c][m], camera.width_px, camera.height_px)
            missed = [name for name, _ in parts]
            if len(missed) >= 7:  # reached only a corner of the image: say where it was
                reached = [n for row in REGION_NAMES for n in row if n not in missed]
                regions = f"all over {cam}'s image, not only the {describe_regions(reached)}"
            else:
                regions = f"in the {describe_regions(missed)} of {cam}'s image"
        note = str(_field(r, 'note') or '')
        if gate == 'max_frame_offset_px':
            why, todo = _frame_offset_advice(cam, value, limit, note)
        else:
            why, todo = _advise(gate, cam, value, limit, regions, unit)
        out.append(Advice(gate, cam, why, todo))
    return tuple(out)


def _float(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def wand_length_hint(
    wand_length_mm: float, errors_mm: Array, *, take: str = '', unit: str = 'mm'
) -> str | None:
    """A sentence when a validation take's wand length looks wrong, else None.

    Args:
        wand_length_mm: the length given for the take, in the capture's unit.
        errors_mm: (V,) signed length errors of its frames (measured - given), the same.
        take: the take's name, for the sentence.
        unit: the capture's length unit, the sentence's label.

    Returns:
        E.g. ``"val500: the wand measures 499.9 mm (median of 1000 frames), 28 % more than
        the 390 mm given: the length is probably wrong; --wand-length 499.9 fits"`` when
        the median measured length is more than :data:`WAND_LENGTH_SUSPECT` off.
    """
    err = np.asarray(errors_mm, dtype=np.float64).reshape(-1)
    err = err[np.isfinite(err)]
    if err.size == 0 or not wand_length_mm > 0:
        return None
    measured = wand_length_mm + float(np.median(err))
    rel = measured / wand_length_mm - 1.0
    if abs(rel) <= WAND_LENGTH_SUSPECT:
        return None
    fits = f'{measured:.1f}'
    return (
        f'{take + ": " if take else ""}the wand measures {measured:.1f} {unit} (median of '
        f'{err.size} frames), {100 * abs(rel):.0f} % {"more" if rel > 0 else "less"} than the '
        f'{wand_length_mm:g} {unit} given: the length is probably wrong; --wand-length {fits} '
        'fits'
    )
