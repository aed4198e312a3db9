"""Error statistics of a refined parameter vector: per-term and static-frame errors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.error_stats import ErrorStats, error_stats
from mocap_calib.core.geometry.camera import (
    Array,
    Rig,
)
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.refine.projection import axis_angles
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import StaticObject

__all__ = ['BeforeAfter', 'TermStatistics', 'static_error_values', 'term_statistics']


# ---------------------------------------------------------------------------------------
# statistics for a given rig


@dataclass(frozen=True, slots=True)
class TermStatistics:
    """Per-term error statistics of a rig on its calibration data (Table 1 / Table S2).

    Attributes:
        three_d_mm, distance_mm, angle_deg, static_reprojection_px: static terms
            (eq. 10-14), the frame re-triangulated with the rig.
        wand_length_mm, wand_reprojection_px: dynamic terms (eq. 15), the wand frames
            re-triangulated with the rig.
        static_mm: the paper's "static error": eq. 10 and eq. 11 errors pooled (mm; the
            angle error is in degrees and reported on its own).
        total_mm: static_mm and wand_length_mm pooled (the paper's "total error").
    """

    three_d_mm: ErrorStats
    distance_mm: ErrorStats
    angle_deg: ErrorStats
    static_reprojection_px: ErrorStats
    wand_length_mm: ErrorStats
    wand_reprojection_px: ErrorStats
    static_mm: ErrorStats
    total_mm: ErrorStats

    def as_dict(self) -> dict[str, dict[str, object]]:
        """JSON-ready mapping term -> statistics."""
        return {name: getattr(self, name).as_dict() for name in self.__dataclass_fields__}


def static_error_values(
    rig: Rig, static_samples: StaticSamples, static_object: StaticObject
) -> dict[str, Array]:
    """Static errors of a rig: the frame re-triangulated with it (eq. 10-14).

    Returns:
        ``three_d_mm`` (M_used,), ``distance_mm`` (P,), ``angle_deg`` (A,),
        ``static_reprojection_px`` (S,): per marker, pair, axis pair and observation;
        ``static_reprojection_camera`` (S,): the camera index of each reprojection.
    """
    uv = np.transpose(static_samples.uv_px, (1, 0, 2))  # (M, C, 2)
    mask = static_samples.mask.T
    X, ok = triangulate(rig.cameras, uv, mask)
    Xt = static_object.markers_w_mm
    three_d = np.linalg.norm(X[ok] - Xt[ok], axis=1)
    pairs = np.array(
        [p for p in static_object.pairs if ok[p[0]] and ok[p[1]]], dtype=np.int64
    ).reshape(-1, 2)
    dist = np.abs(
        np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1)
        - np.linalg.norm(Xt[pairs[:, 0]] - Xt[pairs[:, 1]], axis=1)
    )
    vecs = static_object.axis_vectors
    quads = [
        (vecs[a][0], vecs[a][1], vecs[b][0], vecs[b][1]) for a, b in static_object.axis_angle_pairs
    ]
    quads = [q for q in quads if all(ok[i] for i in q)]
    q = np.array(quads, dtype=np.int64).reshape(-1, 4)
    if q.size:
        th, _, _ = axis_angles(X, q)
        th_true, _, _ = axis_angles(Xt, q)
        angle = np.rad2deg(np.abs(th - th_true))
    else:
        angle = np.zeros(0)
    reproj = []
    reproj_cam = []
    for c, cam in enumerate(rig.cameras):
        rows = mask[:, c] & ok
        if np.any(rows):
            reproj.append(np.linalg.norm(cam.project(X[rows]) - uv[rows, c], axis=1))
            reproj_cam.append(np.full(int(rows.sum()), c, dtype=np.int64))
    return {
        'three_d_mm': three_d,
        'distance_mm': dist,
        'angle_deg': angle,
        'static_reprojection_px': np.concatenate(reproj) if reproj else np.zeros(0),
        'static_reprojection_camera': (
            np.concatenate(reproj_cam) if reproj_cam else np.zeros(0, dtype=np.int64)
        ),
    }


def _wand_errors(
    rig: Rig, wand_samples: WandSamples, wand_length_mm: float
) -> tuple[Array, Array]:
    wand = wand_samples.take(wand_samples.valid)
    f_count = len(wand)
    c_count = len(rig)
    uv = wand.uv_px.reshape(f_count * 2, c_count, 2)
    mask = wand.mask.reshape(f_count * 2, c_count)
    X, ok = triangulate(rig.cameras, uv, mask)
    X = X.reshape(f_count, 2, 3)
    ok2 = ok.reshape(f_count, 2).all(axis=1)
    length = np.abs(np.linalg.norm(X[ok2, 1] - X[ok2, 0], axis=1) - wand_length_mm)
    Xf = X.reshape(-1, 3)
    reproj = []
    for c, cam in enumerate(rig.cameras):
        rows = mask[:, c] & ok
        if np.any(rows):
            reproj.append(np.linalg.norm(cam.project(Xf[rows]) - uv[rows, c], axis=1))
    return length, (np.concatenate(reproj) if reproj else np.zeros(0))


def term_statistics(
    rig: Rig,
    static_samples: StaticSamples,
    wand_samples: WandSamples,
    static_object: StaticObject,
    wand_length_mm: float,
) -> TermStatistics:
    """Mean / SD / min / max of every cost term for ``rig``, re-triangulating with it.

    This is how a rig is scored before and after refinement (the paper's Table 1 and
    Table S2), independent of the optimiser's internal state.
    """
    s = static_error_values(rig, static_samples, static_object)
    length, reproj = _wand_errors(rig, wand_samples, wand_length_mm)
    static_pool = np.concatenate([s['three_d_mm'], s['distance_mm']])
    return TermStatistics(
        three_d_mm=error_stats('three_d_mm', 'mm', s['three_d_mm']),
        distance_mm=error_stats('distance_mm', 'mm', s['distance_mm']),
        angle_deg=error_stats('angle_deg', 'deg', s['angle_deg']),
        static_reprojection_px=error_stats(
            'static_reprojection_px', 'px', s['static_reprojection_px']
        ),
        wand_length_mm=error_stats('wand_length_mm', 'mm', length),
        wand_reprojection_px=error_stats('wand_reprojection_px', 'px', reproj),
        static_mm=error_stats('static_mm', 'mm', static_pool),
        total_mm=error_stats('total_mm', 'mm', np.concatenate([static_pool, length])),
    )


class BeforeAfter:
    """A refinement's :func:`term_statistics` of the initial and of the refined rig,
    computed when first read, then kept.

    A calibration's re-matching (:func:`~mocap_calib.core.rematch.match_refine`) refines
    two or three times and keeps only the last refinement: the statistics of the others
    (each re-triangulates the frame and the wand twice, ~11 ms on paper4) were computed
    and thrown away. The values are those computed at once would be (a pure function of
    the rigs and samples, which are not changed); two threads reading the first time
    may both compute them, equal.
    """

    __slots__ = ('_compute', '_value')

    def __init__(self, compute: Callable[[], tuple[TermStatistics, TermStatistics]]) -> None:
        """``compute()``: (before, after)."""
        self._compute = compute
        self._value: tuple[TermStatistics, TermStatistics] | None = None

    @classmethod
    def of(
        cls,
        initial_rig: Rig,
        refined_rig: Rig,
        static_samples: StaticSamples,
        wand_samples: WandSamples,
        static_object: StaticObject,
        wand_length_mm: float,
    ) -> BeforeAfter:
        """:func:`term_statistics` of ``initial_rig`` and ``refined_rig``, when read."""

        def compute() -> tuple[TermStatistics, TermStatistics]:
            return (
                term_statistics(
                    initial_rig, static_samples, wand_samples, static_object, wand_length_mm
                ),
                term_statistics(
                    refined_rig, static_samples, wand_samples, static_object, wand_length_mm
                ),
            )

        return cls(compute)

    def mapped(self, fn: Callable[[TermStatistics], TermStatistics]) -> BeforeAfter:
        """``fn`` of both statistics (e.g. a change of length unit), when read."""
        return BeforeAfter(lambda: (fn(self.before), fn(self.after)))

    @property
    def before(self) -> TermStatistics:
        """The initial rig's statistics."""
        return self._get()[0]

    @property
    def after(self) -> TermStatistics:
        """The refined rig's statistics."""
        return self._get()[1]

    def _get(self) -> tuple[TermStatistics, TermStatistics]:
        if self._value is None:
            self._value = self._compute()
        return self._value
