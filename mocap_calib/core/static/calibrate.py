"""Static-frame calibration: every camera's initial projection by normalized DLT.

Paper section 2.2: the still three-axis frame is captured by every camera; its blobs are
averaged over the capture, labelled, and each camera is resected by normalized DLT
(eq. 1-2) and decomposed into K, R, t (eq. 3). The world frame is the static object's.

A static target of many points (>= ``refine_min_points``, 20, seen by a camera) also
gives that camera's full model: the DLT is followed by the nonlinear resection with
distortion and zero skew (:mod:`mocap_calib.core.static.resection`); with the paper's 7-marker
frame the stage stays the DLT.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mocap_calib.core.checks import check_field_types
from mocap_calib.core.error_stats import ErrorStats
from mocap_calib.core.errors import CalibrationError, ConfigError, LabelingError, ObservationError
from mocap_calib.core.geometry.camera import Array, Camera, Rig
from mocap_calib.core.geometry.dlt import estimate_distortion
from mocap_calib.core.metrics import static_errors
from mocap_calib.core.observations import Observations
from mocap_calib.core.order_stats import unique
from mocap_calib.core.samples import BoolArray, StaticSamples
from mocap_calib.core.static.labelling import Labeling, LabelingConfig, label_static_blobs
from mocap_calib.core.static.resection import (
    MIN_REFINE_POINTS,
    ResectionConfig,
    ResectionResult,
    resect_camera,
)
from mocap_calib.core.static_object import StaticObject

__all__ = ['StaticConfig', 'StaticCalibration', 'average_static_blobs', 'calibrate_static']

_log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class StaticConfig:
    """Options of the static stage.

    Attributes:
        cluster_radius_px: blobs of different frames closer than this are one marker.
        min_presence: a blob cluster must be in at least this fraction of the frames
            (rarer ones are ghosts and dropped).
        min_marker_presence: each labelled frame marker must be in at least this fraction
            of the frames; less means the frame moved (its blobs jumped to a new place
            part-way) or was hidden part of the time.
        max_spread_px: RMS scatter of a marker over the capture above which the frame is
            taken to have moved (or a blob flickered between two places).
        estimate_distortion: estimate plumb_bob from the static residuals (eq. 4-5).
            Off by default: with 7 markers the DLT leaves 3 residual degrees of freedom,
            too few for 5 coefficients; the wand stage estimates distortion instead.
        labelling: gates of the automatic labelling.
        refine_min_points: a camera that sees at least this many static-object points is
            refined on them after the DLT (nonlinear resection with distortion, zero skew);
            0 = the DLT alone. Must be 0 or >= 20 (15 parameters, two rows a point).
        resection: the nonlinear resection's options.
    """

    cluster_radius_px: float = 3.0
    min_presence: float = 0.5
    min_marker_presence: float = 0.9
    max_spread_px: float = 1.0
    estimate_distortion: bool = False
    labelling: LabelingConfig = field(default_factory=LabelingConfig)
    refine_min_points: int = MIN_REFINE_POINTS
    resection: ResectionConfig = field(default_factory=ResectionConfig)

    def __post_init__(self) -> None:
        check_field_types(self, 'static parameter')
        n = self.refine_min_points
        if not isinstance(n, int) or isinstance(n, bool) or not (n == 0 or n >= MIN_REFINE_POINTS):
            raise ConfigError(
                f'refine_min_points must be 0 (DLT only) or >= {MIN_REFINE_POINTS}, got {n!r}'
            )
        if not self.cluster_radius_px > 0:
            raise ConfigError(f'cluster_radius_px must be > 0, got {self.cluster_radius_px}')
        if not 0 < self.min_presence <= 1:
            raise ConfigError(f'min_presence must be in (0, 1], got {self.min_presence}')
        if not 0 < self.min_marker_presence <= 1:
            raise ConfigError(
                f'min_marker_presence must be in (0, 1], got {self.min_marker_presence}'
            )
        if not self.max_spread_px > 0:
            raise ConfigError(f'max_spread_px must be > 0, got {self.max_spread_px}')


@dataclass(frozen=True, slots=True)
class StaticCalibration:
    """Result of the static stage.

    Attributes:
        rig: one camera per name, DLT-initialised (distortion zero unless estimated), or
            refined on a static target of many points.
        samples: mean labelled marker centroids per camera.
        labelings: per camera the automatic labelling (None when labels were given).
        errors: the static errors of eq. 10-14 for ``rig``.
        resections: per camera the nonlinear resection (None: the DLT camera); empty
            when the stage did not record them.
    """

    rig: Rig
    samples: StaticSamples
    labelings: tuple[Labeling | None, ...]
    errors: dict[str, ErrorStats]
    resections: tuple[ResectionResult | None, ...] = ()


def average_static_blobs(
    obs: Observations, c: int, config: StaticConfig
) -> tuple[Array, Array, int]:
    """Cluster one camera's blobs over the capture into stable blobs.

    Args:
        obs: the static capture.
        c: camera index.
        config: clustering parameters.

    Returns:
        mean_uv_px (K, 2), spread_px (K,) RMS scatter, and the number of frames.
    """
    means, spread, _, n_frames = _cluster_static_blobs(obs, c, config)
    return means, spread, n_frames


def _cluster_static_blobs(
    obs: Observations, c: int, config: StaticConfig
) -> tuple[Array, Array, Array, int]:
    """:func:`average_static_blobs` plus each kept cluster's presence (fraction of frames)."""
    rows = obs.for_camera(c)
    frames = unique(rows.frame)
    if frames.size == 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0), 0
    # each frame's rows in their order (a stable sort by frame), the sums and squares in
    # Python floats: the same operations as numpy's on two-element rows, ~3x faster
    order = np.argsort(rows.frame, kind='stable')
    uv_sorted = rows.uv_px[order]
    bounds = np.searchsorted(rows.frame[order], frames).tolist() + [order.size]
    radius = config.cluster_radius_px
    sums: list[list[float]] = []
    sq: list[float] = []
    counts: list[int] = []
    first: list[tuple[float, float]] = []
    for f_i in range(frames.size):
        uv = uv_sorted[bounds[f_i] : bounds[f_i + 1]]
        if sums:
            means = np.array(sums) / np.array(counts, dtype=np.float64)[:, None]
            d = np.linalg.norm(uv[:, None] - means[None], axis=2)
            nearest = np.argmin(d, axis=1).tolist()
            d_min = d.min(axis=1)
            ranked = np.argsort(d_min).tolist()
            d_near = d_min.tolist()
        else:
            nearest = [-1] * uv.shape[0]
            ranked = np.argsort(np.zeros(uv.shape[0])).tolist()
            d_near = [0.0] * uv.shape[0]
        points = uv.tolist()
        taken: set[int] = set()
        for i in ranked:
            u, v = points[i]
            j = nearest[i]
            if j >= 0 and d_near[i] <= radius and j not in taken:
                taken.add(j)
                sums[j][0] += u
                sums[j][1] += v
                counts[j] += 1
                du = u - first[j][0]
                dv = v - first[j][1]
                sq[j] += du * du + dv * dv
            else:
                sums.append([u, v])
                counts.append(1)
                first.append((u, v))
                sq.append(0.0)
    n_frames = int(frames.size)
    keep = [k for k, n in enumerate(counts) if n >= config.min_presence * n_frames]
    means = np.array([np.array(sums[k]) / counts[k] for k in keep]).reshape(-1, 2)
    # Spread about the mean from the second moment about the first sample.
    spread = np.array(
        [
            np.sqrt(max(sq[k] / counts[k] - float(np.sum((mean - np.array(first[k])) ** 2)), 0.0))
            for k, mean in zip(keep, means, strict=True)
        ]
    )
    presence = np.array([counts[k] / n_frames for k in keep], dtype=np.float64)
    return means, spread, presence, n_frames


def _labelled_means(obs: Observations, c: int, m: int) -> tuple[Array, BoolArray, Array, int]:
    rows = obs.for_camera(c)
    uv = np.zeros((m, 2))
    mask = np.zeros(m, dtype=bool)
    spread = np.zeros(m)
    for j in range(m):
        sel = rows.uv_px[rows.label == j]
        if sel.shape[0]:
            uv[j] = sel.mean(axis=0)
            spread[j] = float(np.sqrt(np.mean(np.sum((sel - uv[j]) ** 2, axis=1))))
            mask[j] = True
    return uv, mask, spread, int(unique(rows.frame).size)


# Long: per camera: label, resect, distortion, check, in order with a message naming the camera at
# each step.
def calibrate_static(
    obs: Observations,
    obj: StaticObject,
    image_sizes_px: Sequence[tuple[int, int]],
    *,
    config: StaticConfig | None = None,
) -> StaticCalibration:
    """Initial rig from a capture of the still static object (paper section 2.2).

    Args:
        obs: static capture; labels are used as given when every row has one (a label is
            the 0-based marker index), else the markers are labelled automatically.
        obj: the static object.
        image_sizes_px: (width, height) per camera, in ``obs.camera_names`` order.
        config: static-stage options.

    Returns:
        The DLT rig, the averaged samples, the labellings and the static errors.

    Raises:
        ObservationError: a camera saw nothing, or the frame moved during the capture.
        LabelingError: a camera's markers could not be identified.
        CalibrationError: a camera has fewer than 6 labelled markers.
    """
    cfg = config or StaticConfig()
    names = obs.camera_names
    if len(image_sizes_px) != len(names):
        raise ConfigError(f'{len(image_sizes_px)} image sizes for {len(names)} cameras')
    m = obj.n_markers
    labelled = obs.has_labels
    if labelled and (obs.label.min() < 0 or obs.label.max() >= m):
        bad = int(obs.label[(obs.label < 0) | (obs.label >= m)][0])
        raise ObservationError(
            f'static observations: label {bad} outside 0..{m - 1} of {obj.name!r}'
        )
    uv_all = np.zeros((len(names), m, 2))
    mask_all = np.zeros((len(names), m), dtype=bool)
    spread_all = np.zeros((len(names), m))
    n_frames = np.zeros(len(names), dtype=np.int64)
    labelings: list[Labeling | None] = []
    cams: list[Camera] = []
    resections: list[ResectionResult | None] = []
    for c, name in enumerate(names):
        if labelled:
            uv, mask, spread, nf = _labelled_means(obs, c, m)
            labelings.append(None)
        else:
            means, spreads, presence, nf = _cluster_static_blobs(obs, c, cfg)
            if nf == 0:
                raise ObservationError(f'camera {name!r}: no blobs in the static capture')
            partial = presence < cfg.min_marker_presence
            try:
                lab = label_static_blobs(means, obj, camera=name, config=cfg.labelling)
            except LabelingError as err:
                if np.any(partial):  # the likelier cause, and the one the user can act on
                    lo, hi = (int(round(f(presence[partial]) * nf)) for f in (np.min, np.max))
                    raise ObservationError(
                        f'camera {name!r}: {int(partial.sum())} of {means.shape[0]} stable '
                        f'blobs were seen in only {lo if lo == hi else f"{lo}-{hi}"} of {nf} '
                        'frames: the frame moved or was hidden during the capture; keep it '
                        f'still and in view ({err})'
                    ) from err
                raise
            hidden = np.flatnonzero(partial[lab.blob_of_marker])
            if hidden.size:
                j = int(hidden[np.argmin(presence[lab.blob_of_marker][hidden])])
                seen = int(round(presence[lab.blob_of_marker[j]] * nf))
                raise ObservationError(
                    f'camera {name!r}: static-frame marker {j + 1} was seen in {seen} of {nf} '
                    f'frames (min_marker_presence {cfg.min_marker_presence:g}): the frame moved '
                    'or was hidden during the capture; keep it still and in view'
                )
            uv = means[lab.blob_of_marker]
            spread = spreads[lab.blob_of_marker]
            mask = np.ones(m, dtype=bool)
            labelings.append(lab)
        if nf == 0:
            raise ObservationError(f'camera {name!r}: no blobs in the static capture')
        moved = np.flatnonzero(mask & (spread > cfg.max_spread_px))
        if moved.size:
            j = int(moved[np.argmax(spread[moved])])
            raise ObservationError(
                f'camera {name!r}: static-frame marker {j + 1} moved {spread[j]:.2f} px RMS '
                f'during the capture (limit {cfg.max_spread_px} px); keep the frame still'
            )
        if int(mask.sum()) < 6:
            raise CalibrationError(
                f'camera {name!r}: saw {int(mask.sum())} labelled frame markers, need 6'
            )
        w, h = image_sizes_px[c]
        cam, res = resect_camera(
            uv[mask],
            obj.markers_w_mm[mask],
            name=name,
            width_px=w,
            height_px=h,
            refine_min_points=cfg.refine_min_points,
            config=cfg.resection,
        )
        resections.append(res)
        if res is not None:
            _log.info(
                'camera %s: nonlinear resection on %d points, RMS %.3f -> %.3f px',
                name,
                res.points,
                res.start_rms_px,
                res.rms_px,
            )
        elif cfg.estimate_distortion:
            dist = estimate_distortion(
                uv[mask], obj.markers_w_mm[mask], cam.K, cam.R_cw, cam.t_cw_mm
            )
            cam = cam.replace(dist=dist)
        _log.info('camera %s: DLT from %d markers, f=%.1f px', name, int(mask.sum()), cam.K[0, 0])
        cams.append(cam)
        uv_all[c] = uv
        mask_all[c] = mask
        spread_all[c] = spread
        n_frames[c] = nf
    rig = Rig(tuple(cams))
    samples = StaticSamples(names, uv_all, mask_all, spread_all, n_frames)
    return StaticCalibration(
        rig, samples, tuple(labelings), static_errors(rig, samples, obj), tuple(resections)
    )
