"""Building a :class:`CostProblem` from the static and wand samples (index arrays, weights)."""

from __future__ import annotations

import numpy as np

from mocap_calib.core.errors import CalibrationError, ConfigError, ObservationError
from mocap_calib.core.geometry.camera import (
    Array,
    Rig,
)
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.refine.parameters import (
    CameraModel,
    CostProblem,
    CostTerms,
    camera_params_from_rig,
    initial_vector,
)
from mocap_calib.core.refine.projection import axis_angles
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import StaticObject

__all__ = ['build_problem']


# ---------------------------------------------------------------------------------------
# building a problem


# Long: the index arrays of the cost (eq. 10-16) built in one pass over the samples; 23 lines are
# the docstring.
def build_problem(
    rig: Rig,
    static_samples: StaticSamples,
    wand_samples: WandSamples,
    static_object: StaticObject,
    wand_length_mm: float,
    *,
    terms: CostTerms = CostTerms.COMPREHENSIVE,
    camera_model: CameraModel | None = None,
    min_wand_frames: int = 20,
) -> tuple[CostProblem, Array]:
    """Index arrays and the initial ``x`` from a rig and its samples.

    Wand frames are used where both markers are seen by >= 2 cameras; their initial 3D
    positions are triangulated through ``rig`` (undistorted DLT + Gauss-Newton).

    Args:
        rig: initial cameras (e.g. the static stage's DLT rig).
        static_samples: the static frame's mean centroids; camera order of ``rig``.
        wand_samples: matched wand frames; camera order of ``rig``.
        static_object: the frame (markers, axes).
        wand_length_mm: ``d_real`` of eq. 15.
        terms: the cost terms.
        camera_model: which camera parameters are free.
        min_wand_frames: fewer usable wand frames raise CalibrationError.

    Returns:
        The problem and the initial parameter vector.

    Raises:
        ObservationError: samples whose cameras do not match the rig.
        ConfigError: a non-positive wand length or no terms.
        CalibrationError: too few usable wand frames, or a camera without observations.
    """
    model = camera_model if camera_model is not None else CameraModel()
    names = rig.names
    if tuple(static_samples.camera_names) != names:
        raise ObservationError(
            f'static samples cameras {list(static_samples.camera_names)} != rig {list(names)}'
        )
    if tuple(wand_samples.camera_names) != names:
        raise ObservationError(
            f'wand samples cameras {list(wand_samples.camera_names)} != rig {list(names)}'
        )
    if not np.isfinite(wand_length_mm) or wand_length_mm <= 0:
        raise ConfigError(f'wand_length_mm must be > 0, got {wand_length_mm}')
    if not terms:
        raise ConfigError('cost terms: at least one term is needed')
    m = static_object.n_markers
    if static_samples.mask.shape[1] != m:
        raise ObservationError(
            f'static samples have {static_samples.mask.shape[1]} markers, the static object '
            f'{static_object.name!r} has {m}'
        )
    valid = wand_samples.valid
    n_valid = int(np.count_nonzero(valid))
    if n_valid < min_wand_frames:
        raise CalibrationError(
            f'only {n_valid} usable wand frames (both markers seen by >= 2 cameras) of '
            f'{len(wand_samples)}, need >= {min_wand_frames}'
        )
    wand = wand_samples.take(valid)
    s_mask = static_samples.mask  # (C, M)
    marker_used = s_mask.sum(axis=0) >= 2
    use_static = bool(terms & CostTerms.STATIC)
    s_obs = s_mask & marker_used[None, :] if use_static else np.zeros_like(s_mask)
    s_cam, s_pt = np.nonzero(s_obs)
    w_f, w_k, w_c = np.nonzero(wand.mask)  # C-order: sorted by frame
    counts = np.bincount(s_cam, minlength=len(names))
    if terms & CostTerms.DYNAMIC:
        counts = counts + np.bincount(w_c, minlength=len(names))
    for c, name in enumerate(names):
        if counts[c] == 0:
            raise CalibrationError(
                f'camera {name!r} has no observations in the selected cost terms; it cannot '
                'be refined (remove it from the rig or check its data)'
            )
    pairs = np.array(
        [p for p in static_object.pairs if marker_used[p[0]] and marker_used[p[1]]],
        dtype=np.int64,
    ).reshape(-1, 2)
    Xt = static_object.markers_w_mm
    pair_true = np.linalg.norm(Xt[pairs[:, 0]] - Xt[pairs[:, 1]], axis=1)
    vecs = static_object.axis_vectors
    quads = []
    for a, b in static_object.axis_angle_pairs:
        q = (vecs[a][0], vecs[a][1], vecs[b][0], vecs[b][1])
        if all(marker_used[i] for i in q):
            quads.append(q)
    angle_idx = np.array(quads, dtype=np.int64).reshape(-1, 4)
    theta_true, _, _ = axis_angles(Xt, angle_idx) if angle_idx.size else (np.zeros(0), None, None)
    if not use_static:
        pairs = pairs[:0]
        pair_true = pair_true[:0]
        angle_idx = angle_idx[:0]
        theta_true = theta_true[:0]
    problem = CostProblem(
        terms=terms,
        camera_names=names,
        image_size_px=np.array([[c.width_px, c.height_px] for c in rig.cameras], dtype=np.int64),
        cam_params0=camera_params_from_rig(rig),
        free=model.free_index,
        markers_true_w_mm=Xt,
        marker_used=marker_used if use_static else np.zeros(m, dtype=bool),
        s_cam_idx=s_cam.astype(np.int64),
        s_pt_idx=s_pt.astype(np.int64),
        s_uv_px=static_samples.uv_px[s_cam, s_pt],
        pair_idx=pairs,
        pair_true_mm=pair_true,
        angle_idx=angle_idx,
        angle_true_rad=np.asarray(theta_true, dtype=np.float64),
        wand_length_mm=float(wand_length_mm),
        frame=wand.frame,
        w_cam_idx=w_c.astype(np.int64),
        w_pt_idx=(2 * w_f + w_k).astype(np.int64),
        w_uv_px=wand.uv_px[w_f, w_k, w_c],
    )
    f_count = len(wand)
    uv = wand.uv_px.reshape(f_count * 2, len(names), 2)
    pts, ok = triangulate(rig.cameras, uv, wand.mask.reshape(f_count * 2, len(names)))
    if not np.all(ok):
        raise CalibrationError(
            f'{int(np.count_nonzero(~ok))} wand points could not be triangulated by the '
            'initial rig (degenerate views)'
        )
    return problem, initial_vector(problem, pts)
