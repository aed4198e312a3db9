"""Matcher gates relative to the wand length and the frame rate: the same matches in any unit.

:class:`~mocap_calib.core.matching.config.MatcherConfig` holds its 3D gates in the capture's
length unit (``track_gate_mm`` 100, ``duplicate_radius_mm`` 30, ``wand_length_tol_mm``
80, ...), tuned on the paper's 250.03 mm wand at 120 Hz. A capture in cm or m, or of a
much longer wand, met them as 100 cm or 100 m gates: one real capture kept 25 of 4,983
frames in one unit, 3,103 in another. :class:`RelativeGates` states the same gates in
wand lengths ``L`` (and, where a gate bounds the motion between two frames, in ``L`` per
second, divided by the frame rate), and :func:`matcher_for_wand` turns them into a
``MatcherConfig`` for one capture. Everything else the matcher compares is a pixel (on
ideal pixels) or dimensionless, and triangulation is scale-equivariant, so a capture
whose rig translations and wand length are scaled by any factor gives the same matches
(``test/core/test_relative_gates.py`` checks 0.01, 1 and 100).

With no wand (``expected_markers != 2``) the length ``L`` is
:func:`rig_reference_length`: a length of the rig's own scale.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from mocap_calib.core.checks import Span, check_ranges
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM

__all__ = [
    'REFERENCE_RATE_HZ',
    'RelativeGates',
    'matcher_for_wand',
    'matcher_for_rig',
    'rig_reference_length',
]

REFERENCE_RATE_HZ = 120.0
"""Frame rate the motion gates were tuned at (the paper's cameras)."""

_L = PAPER_WAND_LENGTH_MM
_RIG_FRACTION = 0.1  # rig_reference_length: a tenth of the cameras' distance
_DEFAULTS = {f.name: f.default for f in fields(MatcherConfig)}


@dataclass(frozen=True, slots=True, kw_only=True)
class RelativeGates:
    """The matcher's 3D gates in wand lengths ``L`` (validated on construction).

    The defaults are ``MatcherConfig``'s millimetre defaults divided by the paper's
    250.03 mm wand (and multiplied by its 120 Hz where they bound the motion), so that
    the paper's wand at 120 Hz matches exactly as before.

    Attributes:
        length_tol: accepted deviation of a triangulated wand length, in L (0.32 L = 80 mm).
        duplicate_radius: hypotheses closer than this are one marker, in L (0.12 = 30 mm).
        min_depth: smallest depth of a point in front of a camera, in L (0.4 = 100 mm).
        track_speed: 3D gate between a track's prediction and a candidate one frame
            later, in L per second (48 L/s = 100 mm per frame at 120 Hz).
        track_growth_speed: growth of that gate per further unseen frame, L/s (4.8 = 10 mm
            per frame at 120 Hz).
    """

    length_tol: float = 80.0 / _L
    duplicate_radius: float = 30.0 / _L
    min_depth: float = 100.0 / _L
    track_speed: float = 100.0 * REFERENCE_RATE_HZ / _L
    track_growth_speed: float = 10.0 * REFERENCE_RATE_HZ / _L

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {f.name: Span(low=0, low_open=f.name != 'track_growth_speed') for f in fields(self)},
            'matcher gate {name!r}: must be a number {span}, got {value!r}',
        )

    @classmethod
    def from_mapping(cls, data: Mapping[str, object], *, source: str = 'gates') -> RelativeGates:
        """From ``{name: value}`` (e.g. ``--gates length_tol=0.1,track_speed=30``).

        Raises:
            ConfigError: an unknown name (the known ones listed) or a bad value.
        """
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ConfigError(f'{source}: unknown gates {unknown}; known: {known}')
        values: dict[str, float] = {}
        for key, value in data.items():
            try:
                values[key] = float(value)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise ConfigError(
                    f'{source}: gate {key!r} must be a number, got {value!r}'
                ) from None
        return cls(**values)


def rig_reference_length(rig: Rig) -> float:
    """A length of the rig's own scale for captures without a wand, in the rig's unit.

    A tenth of the median distance of the cameras from the point nearest to all their
    optical axes (the capture volume; about the paper's wand on its 4-camera rig), or
    from the world origin when the axes do not meet in front of the cameras.
    """
    centres = np.array([c.center_w_mm for c in rig.cameras])
    axes = np.array([c.R_cw[2] for c in rig.cameras])  # optical axes in the world
    # least-squares point nearest to the lines centre + s axis
    proj = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    A = proj.sum(axis=0)
    b = np.einsum('cij,cj->i', proj, centres)
    target = np.zeros(3)
    if len(rig) > 1 and np.linalg.cond(A) < 1e8:
        p = np.linalg.solve(A, b)
        if np.all(np.einsum('ci,ci->c', p - centres, axes) > 0):
            target = p
    return float(_RIG_FRACTION * np.median(np.linalg.norm(centres - target, axis=1)))


def matcher_for_wand(
    length: float,
    *,
    base: MatcherConfig | None = None,
    gates: RelativeGates | None = None,
    rate_hz: float | None = None,
    length_gate: bool | None = None,
) -> MatcherConfig:
    """The matcher settings of a capture with a wand of ``length`` (any unit).

    Args:
        length: the wand length (or :func:`rig_reference_length`), the capture's unit.
        base: the unit-free settings (pixel gates, gains, counts); its 3D gates that
            are at ``MatcherConfig``'s defaults are replaced (one set to another value is
            the user's, in the capture's unit, and kept).
        gates: the 3D gates in wand lengths.
        rate_hz: the capture's frame rate (default :data:`REFERENCE_RATE_HZ`).
        length_gate: gate matched wands on ``length`` (default: when ``base`` has a wand
            length gate, and ``base`` expects 2 markers).

    Raises:
        ConfigError: a length or rate that is not a positive number.
    """
    if not (math.isfinite(length) and length > 0):
        raise ConfigError(f'wand length must be > 0, got {length}')
    rate = REFERENCE_RATE_HZ if rate_hz is None else rate_hz
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigError(f'frame rate must be > 0 Hz, got {rate}')
    cfg = base if base is not None else MatcherConfig()
    g = gates if gates is not None else RelativeGates()
    use_length = cfg.wand_length_mm is not None if length_gate is None else length_gate
    scaled = {
        'wand_length_tol_mm': g.length_tol * length,
        'duplicate_radius_mm': g.duplicate_radius * length,
        'min_depth_mm': g.min_depth * length,
        'track_gate_mm': g.track_speed * length / rate,
        'track_gate_growth_mm': g.track_growth_speed * length / rate,
    }
    # a gate set in ``base`` (not MatcherConfig's default) is the user's own, in the
    # capture's unit: it stays
    changes: dict[str, Any] = {k: v for k, v in scaled.items() if getattr(cfg, k) == _DEFAULTS[k]}
    return dataclasses.replace(
        cfg,
        wand_length_mm=float(length) if use_length and cfg.expected_markers == 2 else None,
        **changes,
    )


def matcher_for_rig(
    rig: Rig,
    base: MatcherConfig,
    *,
    gates: RelativeGates | None = None,
    rate_hz: float | None = None,
    length_gate: bool = True,
) -> MatcherConfig:
    """The matcher of a capture through ``rig``: ``base`` with its 3D gates in wand lengths.

    What the live matcher node runs on each rig it receives, as ``mocap-calib match`` and
    the offline pipeline do: with ``base.wand_length_mm`` (the wand in the rig's unit) the
    gates scale with it and it gates the matched lengths; without (None: unknown) there is
    no length gate and the gates scale with :func:`rig_reference_length` (the rig's own
    scale). Either way the same capture in another unit matches alike. ``length_gate``
    False keeps the wand length for the scale only (no length gate: the offline
    pipeline's first matching).

    Raises:
        ConfigError: a rate that is not a positive number.
    """
    length = base.wand_length_mm
    return matcher_for_wand(
        length if length is not None else rig_reference_length(rig),
        base=base,
        gates=gates,
        rate_hz=rate_hz,
        length_gate=length is not None and length_gate,
    )
