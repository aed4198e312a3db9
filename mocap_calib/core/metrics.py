"""Error statistics of a calibration: the paper's static errors (eq. 10-14) and wand lengths.

These are evaluation figures computed from a finished rig by re-triangulating (what a
user of the calibration would get), as the paper's Tables 1 and 3 report them: mean,
SD, min and max per term.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mocap_calib.core.error_stats import ErrorStats, error_stats
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.triangulate import reprojection_px, triangulate
from mocap_calib.core.observations import IntArray
from mocap_calib.core.refine.cost_stats import static_error_values
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import StaticObject

__all__ = [
    'static_errors',
    'static_frame_scale',
    'wand_length_errors',
    'axis_angles_deg',
    'summarize_lengths',
    'coverage_grid',
    'wand_reprojection_px',
]


def axis_angles_deg(points_w_mm: Array, obj: StaticObject) -> Array:
    """(A,) angle between every pair of object axes, degrees (eq. 13).

    Args:
        points_w_mm: (M, 3) marker positions (reconstructed or true).
        obj: the object defining axes; an axis' vector is outer minus inner marker.
    """
    vecs = [points_w_mm[j] - points_w_mm[i] for i, j in obj.axis_vectors]
    out = []
    for a, b in obj.axis_angle_pairs:
        va, vb = vecs[a], vecs[b]
        c = float(np.dot(va, vb) / (np.linalg.norm(va) * np.linalg.norm(vb)))
        out.append(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return np.array(out)


def static_frame_scale(rig: Rig, samples: StaticSamples, obj: StaticObject) -> float:
    """Relative size of the static frame as ``rig`` reconstructs it (1 = its true size).

    The frame markers seen by two or more cameras are triangulated; the scale is the
    least-squares factor s minimising sum (d_rec - s d_true)^2 over every pair of those
    markers (the distances of eq. 11): s = sum(d_rec d_true) / sum(d_true^2).

    Args:
        rig: cameras in the order of ``samples``.
        samples: mean static-frame centroids (C, M, 2) with mask (C, M).
        obj: the static object (true marker positions (M, 3), mm).

    Returns:
        s, or NaN when fewer than two markers triangulate.
    """
    X, ok = triangulate(rig.cameras, np.swapaxes(samples.uv_px, 0, 1), samples.mask.T)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return float('nan')
    i, j = np.triu_indices(idx.size, 1)
    d_rec = np.linalg.norm(X[idx[i]] - X[idx[j]], axis=1)
    d_true = np.linalg.norm(obj.markers_w_mm[idx[i]] - obj.markers_w_mm[idx[j]], axis=1)
    return float(np.dot(d_rec, d_true) / np.dot(d_true, d_true))


def static_errors(rig: Rig, samples: StaticSamples, obj: StaticObject) -> dict[str, ErrorStats]:
    """The static error terms of the paper for a rig (eq. 10-14), as named statistics.

    The frame markers are triangulated from every camera that saw them (the one
    computation is :func:`mocap_calib.core.refine.cost_stats.static_error_values`); then
    ``static_3d`` = |X_true - X_rec| (eq. 10, mm), ``static_distance`` over all marker
    pairs (eq. 11, mm), ``static_angle`` between the axes (eq. 12-13, degrees),
    ``static_reprojection`` (eq. 14, px) and ``reprojection/<camera>`` per camera.

    Args:
        rig: cameras in the order of ``samples``.
        samples: mean static-frame centroids (C, M, 2) with mask (C, M).
        obj: the static object (true marker positions).
    """
    e = static_error_values(rig, samples, obj)
    out = {
        'static_3d': error_stats('static_3d', 'mm', e['three_d_mm']),
        'static_distance': error_stats('static_distance', 'mm', e['distance_mm']),
    }
    if e['angle_deg'].size:
        out['static_angle'] = error_stats('static_angle', 'deg', e['angle_deg'])
    rep = e['static_reprojection_px']
    out['static_reprojection'] = error_stats('static_reprojection', 'px', rep)
    for c, name in enumerate(rig.names):
        key = f'reprojection/{name}'
        out[key] = error_stats(key, 'px', rep[e['static_reprojection_camera'] == c])
    return out


def wand_length_errors(
    rig: Rig, samples: WandSamples, wand_length_mm: float, *, points_w_mm: Array | None = None
) -> tuple[Array, IntArray]:
    """Signed wand-length error per valid frame (eq. 15 without the absolute value).

    ``points_w_mm``: (F, 2, 3) the markers of ``samples`` triangulated under ``rig``
    already, NaN where not (:func:`~mocap_calib.core.inliers.wand_points`); None =
    triangulated here.

    Returns:
        errors_mm (V,) = |X1 - X2| - L for the V frames where both markers triangulate,
        and the frame numbers (V,) they belong to.
    """
    if points_w_mm is None:
        f = len(samples)
        c = len(rig)
        uv = samples.uv_px.reshape(f * 2, c, 2)
        mask = samples.mask.reshape(f * 2, c)
        X, valid = triangulate(rig.cameras, uv, mask)
        X = X.reshape(f, 2, 3)
        ok = valid.reshape(f, 2).all(axis=1)
    else:
        X = points_w_mm
        ok = np.isfinite(X).all(axis=(1, 2))
    lengths = np.linalg.norm(X[ok, 0] - X[ok, 1], axis=1)
    return lengths - wand_length_mm, samples.frame[ok]


def summarize_lengths(name: str, errors_mm: Sequence[float] | Array) -> ErrorStats:
    """Statistics of |length error| (eq. 15), as the paper's Table 3 reports."""
    return error_stats(name, 'mm', np.abs(np.asarray(errors_mm, dtype=np.float64)))


def coverage_grid(uv_px: Array, width_px: int, height_px: int, cells: tuple[int, int]) -> Array:
    """(rows, cols) sample count per image cell (operator feedback and a quality gate).

    Args:
        uv_px: (N, 2) observed pixels of one camera.
        width_px, height_px: image size.
        cells: (cols, rows) of the grid.
    """
    cols, rows = cells
    if uv_px.shape[0] == 0:
        return np.zeros((rows, cols))
    ci = np.clip((uv_px[:, 0] + 0.5) * cols / width_px, 0, cols - 1e-9).astype(np.int64)
    ri = np.clip((uv_px[:, 1] + 0.5) * rows / height_px, 0, rows - 1e-9).astype(np.int64)
    grid = np.zeros(rows * cols)
    np.add.at(grid, ri * cols + ci, 1.0)
    return grid.reshape(rows, cols)


def wand_reprojection_px(rig: Rig, samples: WandSamples) -> Array:
    """(F, 2, C) reprojection error of every wand observation after re-triangulation, px.

    NaN where a marker was not seen or could not be triangulated.
    """
    f = len(samples)
    c = len(rig)
    uv = samples.uv_px.reshape(f * 2, c, 2)
    mask = samples.mask.reshape(f * 2, c)
    X, valid = triangulate(rig.cameras, uv, mask)
    err = reprojection_px(rig.cameras, X, uv, mask & valid[:, None])
    return err.reshape(f, 2, c)
