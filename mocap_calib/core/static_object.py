"""The static calibration object: known 3D marker positions, optionally on labelled axes.

The default is the paper's three-axis frame (section 2.1): two markers on X, three on Y,
two on Z, measured by a CMM; its Z axis detaches and becomes the 250.03 mm wand. Any set
of >= 6 non-coplanar known points works as a static object; axes (marker indices from
the origin outwards) enable automatic labelling and the angle error of eq. 12-13.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array

__all__ = ['StaticObject', 'THREE_AXIS_FRAME', 'PAPER_WAND_LENGTH_MM']

PAPER_WAND_LENGTH_MM = 250.03

_MIN_MARKERS = 6


@dataclass(frozen=True, slots=True)
class StaticObject:
    """A rigid object with M known marker positions in the world (its own) frame.

    Attributes:
        name: a label for messages.
        markers_w_mm: (M, 3) marker centres, mm, M >= 6, not coplanar.
        axes: marker indices along each axis, from the origin outwards; empty when the
            object has no axis structure (then observations must carry labels).
        axis_names: one name per axis (``x``, ``y``, ``z``).
        wand_length_mm: centre distance of the detachable wand, if the object has one.
    """

    name: str
    markers_w_mm: Array
    axes: tuple[tuple[int, ...], ...] = ()
    axis_names: tuple[str, ...] = ()
    wand_length_mm: float | None = None

    def __post_init__(self) -> None:
        pts = np.array(self.markers_w_mm, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ConfigError(
                f'static object {self.name!r}: markers must be (M, 3), got {pts.shape}'
            )
        if pts.shape[0] < _MIN_MARKERS:
            raise ConfigError(
                f'static object {self.name!r}: needs >= {_MIN_MARKERS} markers, got {pts.shape[0]}'
            )
        if not np.all(np.isfinite(pts)):
            raise ConfigError(f'static object {self.name!r}: marker coordinates must be finite')
        sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        if sv[2] < 1e-3 * sv[0]:
            raise ConfigError(
                f'static object {self.name!r}: markers are coplanar (singular values '
                f'{np.round(sv, 3).tolist()}); DLT needs a 3D object'
            )
        pts.setflags(write=False)
        object.__setattr__(self, 'markers_w_mm', pts)
        axes = tuple(tuple(int(i) for i in ax) for ax in self.axes)
        object.__setattr__(self, 'axes', axes)
        object.__setattr__(self, 'axis_names', tuple(self.axis_names))
        if axes:
            if len(self.axis_names) != len(axes):
                raise ConfigError(
                    f'static object {self.name!r}: {len(axes)} axes but '
                    f'{len(self.axis_names)} axis names'
                )
            flat = [i for ax in axes for i in ax]
            m = pts.shape[0]
            if sorted(flat) != list(range(m)):
                raise ConfigError(
                    f'static object {self.name!r}: axes must use every marker index '
                    f'0..{m - 1} exactly once, got {flat}'
                )
            if any(len(ax) < 2 for ax in axes):
                raise ConfigError(f'static object {self.name!r}: every axis needs >= 2 markers')
        if self.wand_length_mm is not None and not self.wand_length_mm > 0:
            raise ConfigError(
                f'static object {self.name!r}: wand_length_mm must be > 0, got '
                f'{self.wand_length_mm}'
            )

    @property
    def n_markers(self) -> int:
        """M, the number of markers."""
        return int(self.markers_w_mm.shape[0])

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        """All unique marker pairs (21 for seven markers; eq. 11)."""
        return tuple(combinations(range(self.n_markers), 2))

    @property
    def axis_vectors(self) -> tuple[tuple[int, int], ...]:
        """Per axis the (inner, outer) marker indices whose difference is its direction."""
        return tuple((ax[0], ax[-1]) for ax in self.axes)

    @property
    def axis_angle_pairs(self) -> tuple[tuple[int, int], ...]:
        """Index pairs of axes whose angle enters eq. 12 (every pair of axes)."""
        return tuple(combinations(range(len(self.axes)), 2))

    @classmethod
    def from_mapping(
        cls, data: Mapping[str, object], *, source: str = 'static object'
    ) -> StaticObject:
        """Build from a parsed YAML mapping (``config/three_axis_frame.yaml`` schema).

        Keys: ``name``, ``markers_mm`` (list of [x, y, z]), optional ``axes`` (mapping
        axis name -> list of marker indices, origin outwards; 0-based), optional
        ``wand_length_mm``. Unknown keys are refused.
        """
        allowed = {'format', 'name', 'markers_mm', 'axes', 'wand_length_mm'}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ConfigError(f'{source}: unknown keys {unknown}; allowed: {sorted(allowed)}')
        if 'markers_mm' not in data:
            raise ConfigError(f'{source}: missing key markers_mm')
        fmt = data.get('format', 'mocap_calib/static_object/1')
        if fmt != 'mocap_calib/static_object/1':
            raise ConfigError(f'{source}: unsupported format {fmt!r}')
        try:
            markers = np.array(data['markers_mm'], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ConfigError(f'{source}: markers_mm must be a list of [x, y, z] numbers') from err
        axes_raw = data.get('axes') or {}
        if not isinstance(axes_raw, Mapping):
            raise ConfigError(f'{source}: axes must map an axis name to marker indices')
        names = tuple(str(k) for k in axes_raw)
        try:
            axes = tuple(tuple(int(i) for i in axes_raw[k]) for k in axes_raw)
        except (TypeError, ValueError) as err:
            raise ConfigError(f'{source}: axes must list integer marker indices') from err
        wand = data.get('wand_length_mm')
        try:
            wand_mm = None if wand is None else float(wand)  # type: ignore[arg-type]
        except (TypeError, ValueError) as err:
            raise ConfigError(f'{source}: wand_length_mm must be a number, got {wand!r}') from err
        return cls(
            name=str(data.get('name', 'static object')),
            markers_w_mm=markers,
            axes=axes,
            axis_names=names,
            wand_length_mm=wand_mm,
        )


THREE_AXIS_FRAME = StaticObject(
    name='three_axis_frame',
    markers_w_mm=np.array(
        [
            [261.0510, -0.0730, 8.9900],  # 1: X axis, inner
            [511.0730, -0.1100, 8.7910],  # 2: X axis, outer
            [-0.0340, 210.9900, 9.0550],  # 3: Y axis, inner
            [0.1910, 411.0360, 9.0240],  # 4: Y axis, middle
            [0.1210, 610.9330, 9.2030],  # 5: Y axis, outer
            [11.7680, 12.2170, 249.0830],  # 6: Z axis, lower
            [11.5120, 12.7440, 499.1100],  # 7: Z axis, upper
        ]
    ),
    axes=((0, 1), (2, 3, 4), (5, 6)),
    axis_names=('x', 'y', 'z'),
    wand_length_mm=PAPER_WAND_LENGTH_MM,
)
"""The paper's frame (section 2.1), marker numbers 1-7 as indices 0-6."""
