"""The report's pictures of the rig: frustums and capture volume, residual and coverage maps.

:func:`plot_rig` draws every camera as its viewing frustum (the image corners,
undistorted and back-projected) with its name at the apex, the three-axis frame and the
covered volume: the convex hull of the triangulated calibration wand markers (where the
calibration was measured; outside it the rig is extrapolated), in a 3D view and from
above. :func:`plot_residual_maps` shows per camera, side by side, the mean reprojection
residual of the wand observations in each cell of the image (where the model fits worse:
the edges, distortion) and the number of observations per cell (the coverage the gates
judge). Both return PNG bytes (matplotlib Agg, no display).
"""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np

from mocap_calib.core.geometry.camera import Array, Camera, Rig
from mocap_calib.core.metrics import coverage_grid, wand_reprojection_px
from mocap_calib.core.samples import WandSamples
from mocap_calib.core.static_object import StaticObject

__all__ = [
    'figure',
    'png',
    'frustum_corners_w_mm',
    'covered_hull',
    'plot_rig',
    'plot_residual_maps',
    'residual_grid',
    'RESIDUAL_CELLS',
]

RESIDUAL_CELLS = (16, 12)
"""(cols, rows) of the residual and coverage maps."""


def figure(w_in: float, h_in: float, *, layout: str | None = 'constrained') -> Any:
    """A matplotlib Figure (no pyplot state), 100 dpi, constrained layout by default."""
    from matplotlib.figure import Figure

    return Figure(figsize=(w_in, h_in), dpi=100, layout=layout)


def png(fig: Any) -> bytes:
    """The figure as PNG bytes (no timestamp metadata: the same figure, the same bytes)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format='png', metadata={'Software': None})
    return buf.getvalue()


def frustum_corners_w_mm(cam: Camera, depth_mm: float) -> Array:
    """(4, 3) image corners of ``cam`` back-projected to ``depth_mm`` along its axis, mm.

    The corners are the pixel edges (OpenCV convention: (-0.5, -0.5) ... (w - 0.5,
    h - 0.5)), undistorted, so a wide lens draws a wide frustum. Order: top-left,
    top-right, bottom-right, bottom-left.
    """
    w, h = cam.width_px, cam.height_px
    corners_px = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    xy = cam.undistort_to_normalized(corners_px)
    p_cam = np.column_stack([xy * depth_mm, np.full(4, depth_mm)])
    return np.asarray((p_cam - cam.t_cw_mm) @ cam.R_cw)  # R^T (p - t), row-wise


def covered_hull(points_w_mm: Array, unit_mm: float = 1.0) -> tuple[Array, float] | None:
    """The convex hull of the wand markers: (T, 3, 3) triangles (world, in the capture's
    unit, ``unit_mm`` mm long) and its volume, m^3.

    None for fewer than 4 points or points on a plane or a line.
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(points_w_mm, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 4:
        return None
    try:
        hull = ConvexHull(pts)
    except QhullError:
        return None
    return pts[hull.simplices], float(hull.volume) * (unit_mm * 1e-3) ** 3


def _frustum_depth_mm(rig: Rig, centre_w_mm: Array) -> float:
    d = [float(np.linalg.norm(cam.center_w_mm - centre_w_mm)) for cam in rig.cameras]
    return 0.35 * float(np.median(d)) if d and np.median(d) > 0 else 500.0


def plot_rig(
    rig: Rig, points_w_mm: Array | None, frame: StaticObject | None, *, unit: str = 'mm'
) -> bytes:
    """The rig in 3D and from above: frustums with names, the frame, the covered volume.

    Args:
        rig: the calibration.
        points_w_mm: (N, 3) triangulated calibration wand markers, or None.
        frame: the static object (its markers are drawn), or None.
        unit: the capture's length unit (that of the rig and the points): the axes' label.
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from mocap_calib.core.gates import LENGTH_UNITS_MM

    pts = None if points_w_mm is None or len(points_w_mm) == 0 else np.asarray(points_w_mm)
    centres = np.array([cam.center_w_mm for cam in rig.cameras])
    centre = np.median(pts, axis=0) if pts is not None else np.zeros(3)
    depth = _frustum_depth_mm(rig, centre)
    frusta = [frustum_corners_w_mm(cam, depth) for cam in rig.cameras]
    hull = covered_hull(pts, LENGTH_UNITS_MM[unit]) if pts is not None else None
    colours = [f'C{i % 10}' for i in range(len(rig))]

    fig = figure(12.0, 6.0)
    ax3 = fig.add_subplot(1, 2, 1, projection='3d')
    ax2 = fig.add_subplot(1, 2, 2)
    if hull is not None:
        tris, vol_m3 = hull
        ax3.add_collection3d(
            Poly3DCollection(list(tris), facecolor='tab:cyan', alpha=0.12, edgecolor='none')
        )
        label = f'covered volume (wand markers), {vol_m3:.2f} m^3'
        ax2.fill(*_hull_2d(pts)[:, :2].T, color='tab:cyan', alpha=0.25, label=label)
        ax3.plot([], [], [], color='tab:cyan', lw=6, alpha=0.4, label=label)
    if pts is not None:
        ax3.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1, c='0.55', alpha=0.5)
    axis_len = 0.6 * depth
    for k, colour in enumerate(('tab:red', 'tab:green', 'tab:blue')):
        v = np.zeros(3)
        v[k] = axis_len
        ax3.plot([0, v[0]], [0, v[1]], [0, v[2]], color=colour, lw=2)
        ax3.text(v[0], v[1], v[2], 'XYZ'[k], color=colour)
        if k < 2:
            ax2.annotate(
                '',
                xy=(v[0], v[1]),
                xytext=(0, 0),
                arrowprops={'arrowstyle': '->', 'color': colour, 'lw': 2},
            )
            ax2.text(v[0], v[1], ' ' + 'XY'[k], color=colour)
    if frame is not None:
        m = frame.markers_w_mm
        ax3.scatter(m[:, 0], m[:, 1], m[:, 2], s=14, c='k', label=f'frame {frame.name}')
        ax2.plot(m[:, 0], m[:, 1], 'k.', ms=5)
    for cam, c, far, col in zip(rig.cameras, centres, frusta, colours, strict=True):
        # one polyline per camera: apex, each corner and back, then the far rectangle
        path = np.array([c, far[0], c, far[1], c, far[2], c, far[3], far[0], far[1], far[2],
                         far[3], far[0]])  # fmt: skip
        ax3.plot(path[:, 0], path[:, 1], path[:, 2], color=col, lw=1)
        ax2.plot(path[:8, 0], path[:8, 1], color=col, lw=0.8)
        ax3.add_collection3d(Poly3DCollection([far], facecolor=col, alpha=0.15))
        ax2.fill(far[:, 0], far[:, 1], color=col, alpha=0.15)
        ax3.scatter([c[0]], [c[1]], [c[2]], s=25, color=col)
        ax3.text(c[0], c[1], c[2], f'  {cam.name}', color=col, fontsize=10, fontweight='bold')
        ax2.plot([c[0]], [c[1]], 'o', color=col)
        ax2.annotate(
            cam.name,
            (c[0], c[1]),
            textcoords='offset points',
            xytext=(4, 4),
            color=col,
            fontsize=10,
            fontweight='bold',
        )
    everything = np.vstack(
        [centres, np.zeros((1, 3)), *frusta] + ([pts] if pts is not None else [])
    )
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    mid = 0.5 * (lo + hi)
    half = 0.5 * float(np.max(hi - lo)) or 1000.0
    ax3.set_xlim(mid[0] - half, mid[0] + half)
    ax3.set_ylim(mid[1] - half, mid[1] + half)
    ax3.set_zlim(mid[2] - half, mid[2] + half)
    ax3.set_box_aspect((1, 1, 1))
    ax3.set_xlabel(f'X ({unit})')
    ax3.set_ylabel(f'Y ({unit})')
    ax3.set_zlabel(f'Z ({unit})')
    ax3.set_title('cameras (frustums) and covered volume')
    ax3.legend(loc='upper left', fontsize=8)
    ax2.set_aspect('equal', adjustable='datalim')
    ax2.set_xlabel(f'X ({unit})')
    ax2.set_ylabel(f'Y ({unit})')
    ax2.set_title('from above (world Z up)')
    ax2.grid(True, lw=0.3)
    if hull is not None:
        ax2.legend(loc='best', fontsize=8)
    return png(fig)


def _hull_2d(pts: Array) -> Array:
    from scipy.spatial import ConvexHull, QhullError

    try:
        h = ConvexHull(pts[:, :2])
    except QhullError:
        return pts[:0]
    return np.asarray(pts[h.vertices])


def residual_grid(
    cam: Camera, uv_px: Array, err_px: Array, cells: tuple[int, int] = RESIDUAL_CELLS
) -> tuple[Array, Array]:
    """Mean reprojection residual and observation count per image cell of one camera.

    Args:
        cam: the camera (image size).
        uv_px: (N, 2) observed pixels.
        err_px: (N,) reprojection residual of each, px (NaN = not triangulated: skipped).
        cells: (cols, rows) of the grid.

    Returns:
        ``(mean_px, count)``, both (rows, cols); ``mean_px`` is NaN where no residual.
    """
    ok = np.isfinite(err_px)
    uv, err = uv_px[ok], err_px[ok]
    count = coverage_grid(uv, cam.width_px, cam.height_px, cells)
    cols, rows = cells
    total = np.zeros(rows * cols)
    if len(uv):
        ci = np.clip((uv[:, 0] + 0.5) * cols / cam.width_px, 0, cols - 1e-9).astype(np.int64)
        ri = np.clip((uv[:, 1] + 0.5) * rows / cam.height_px, 0, rows - 1e-9).astype(np.int64)
        np.add.at(total, ri * cols + ci, err)
    with np.errstate(invalid='ignore', divide='ignore'):
        mean = np.where(count.reshape(-1) > 0, total / np.maximum(count.reshape(-1), 1), np.nan)
    return mean.reshape(rows, cols), count


def plot_residual_maps(rig: Rig, wand: WandSamples) -> bytes:
    """Per camera: the mean wand reprojection residual across the image, and the coverage.

    Two cameras per row, each as a pair of maps (residual, px; observations per cell),
    each kind on one colour scale for every camera (two colour bars, which keeps the
    figure cheap to draw: the calibrator node writes it after every calibration); cells
    the wand never reached are grey.
    """
    import matplotlib as mpl

    rep = wand_reprojection_px(rig, wand)
    grids = []
    for c, cam in enumerate(rig.cameras):
        m = wand.mask[:, :, c]
        grids.append(residual_grid(cam, wand.uv_px[:, :, c][m], rep[:, :, c][m]))
    finite = np.concatenate([g[0][np.isfinite(g[0])] for g in grids] + [np.zeros(1)])
    vmax = float(np.percentile(finite, 99)) if finite.size > 1 else 1.0
    vmax = vmax if vmax > 0 else 1.0
    cmax = max(1.0, max(float(g[1].max()) for g in grids))
    n = len(rig)
    pairs = 2 if n > 1 else 1
    rows = math.ceil(n / pairs)
    # A fixed grid: the constrained layout of 2 x C small axes costs more than the drawing.
    height_in = 2.5 * rows + 1.55
    fig = figure(6.4 * pairs, height_in, layout=None)
    axes = fig.subplots(
        rows,
        2 * pairs,
        squeeze=False,
        gridspec_kw={
            'left': 0.05,
            'right': 0.99,
            'top': 1 - 0.55 / height_in,
            'bottom': 1.2 / height_in,
            'wspace': 0.3,
            'hspace': 0.45,
        },
    )
    res_cmap = mpl.colormaps['magma_r'].with_extremes(bad='0.85')
    cov_cmap = mpl.colormaps['viridis'].with_extremes(bad='0.85')
    for c, (cam, (mean, count)) in enumerate(zip(rig.cameras, grids, strict=True)):
        ax_r = axes[c // pairs][2 * (c % pairs)]
        ax_c = axes[c // pairs][2 * (c % pairs) + 1]
        ext = (0, cam.width_px, cam.height_px, 0)
        im_r = ax_r.imshow(mean, extent=ext, cmap=res_cmap, vmin=0, vmax=vmax, aspect='auto')
        shown = np.where(count > 0, count, np.nan)
        im_c = ax_c.imshow(shown, extent=ext, cmap=cov_cmap, vmin=0, vmax=cmax, aspect='auto')
        e = rep[:, :, c][wand.mask[:, :, c]]
        e = e[np.isfinite(e)]
        rms = float(np.sqrt(np.mean(e * e))) if e.size else math.nan
        ax_r.set_title(f'{cam.name}: residual (RMS {rms:.3f} px)', fontsize=9)
        ax_c.set_title(
            f'{cam.name}: coverage ({100 * float(np.mean(count > 0)):.0f} % of '
            f'cells, {int(count.sum())} obs)',
            fontsize=9,
        )
        for ax in (ax_r, ax_c):
            ax.set_xlabel('u (px)', fontsize=8)
            ax.set_ylabel('v (px)', fontsize=8)
            ax.tick_params(labelsize=7)
    for k in range(n, rows * pairs):
        axes[k // pairs][2 * (k % pairs)].set_axis_off()
        axes[k // pairs][2 * (k % pairs) + 1].set_axis_off()
    bar_h = 0.12 / height_in
    for im, label, x0 in (
        (im_r, 'mean reprojection residual per cell (px)', 0.08),
        (im_c, 'wand observations per cell', 0.56),
    ):
        cax = fig.add_axes((x0, 0.42 / height_in, 0.36, bar_h))
        fig.colorbar(im, cax=cax, orientation='horizontal').set_label(label, fontsize=8)
        cax.tick_params(labelsize=7)
    fig.suptitle(
        'per camera: mean wand reprojection residual per image cell, and the '
        'observations per cell (grey: the wand never reached it)',
        y=1 - 0.12 / height_in,
        va='top',
    )
    return png(fig)
