"""Which camera parameters a refinement holds fixed: ``--fix intrinsics,cam0:pose``.

A fix list names parameter groups or single parameters of
:data:`mocap_calib.core.refine.parameters.CAMERA_PARAMS`, each for every camera or, prefixed with a
camera name and a colon, for one camera:

=============  ============================================
``intrinsics``  ``fx fy cx cy skew``
``distortion``  ``k1 k2 p1 p2 k3``
``pose``        ``rx ry rz tx ty tz`` (rotation and translation)
=============  ============================================

Fixing one camera's pose also fixes the world frame of a wand-only refinement (the
gauge its terms leave free), as easyWand fixes its first camera.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.refine.parameters import CAMERA_PARAMS

__all__ = ['PARAMETER_GROUPS', 'FixSpec', 'parse_fix']

PARAMETER_GROUPS: dict[str, tuple[str, ...]] = {
    'intrinsics': ('fx', 'fy', 'cx', 'cy', 'skew'),
    'distortion': ('k1', 'k2', 'p1', 'p2', 'k3'),
    'pose': ('rx', 'ry', 'rz', 'tx', 'ty', 'tz'),
}
"""The groups of ``--fix`` and their parameters."""


@dataclass(frozen=True, slots=True)
class FixSpec:
    """A parsed fix list.

    Attributes:
        everywhere: parameters fixed for every camera.
        per_camera: ``(camera, parameter)`` pairs fixed for one camera.
    """

    everywhere: frozenset[str] = frozenset()
    per_camera: frozenset[tuple[str, str]] = frozenset()

    def is_empty(self) -> bool:
        """True when nothing is fixed."""
        return not self.everywhere and not self.per_camera

    def describe(self) -> str:
        """Human-readable list, e.g. ``fx fy (every camera); cam0: rx ry rz tx ty tz``."""
        parts = []
        if self.everywhere:
            names = [p for p in CAMERA_PARAMS if p in self.everywhere]
            parts.append(f'{" ".join(names)} (every camera)')
        cams = sorted({c for c, _ in self.per_camera})
        for cam in cams:
            names = [p for p in CAMERA_PARAMS if (cam, p) in self.per_camera]
            parts.append(f'{cam}: {" ".join(names)}')
        return '; '.join(parts) if parts else 'nothing'


def _params(word: str, where: str) -> tuple[str, ...]:
    if word in PARAMETER_GROUPS:
        return PARAMETER_GROUPS[word]
    if word in CAMERA_PARAMS:
        return (word,)
    raise ConfigError(
        f'{where}: unknown parameter group {word!r}; choose a group '
        f'{sorted(PARAMETER_GROUPS)} or a parameter {list(CAMERA_PARAMS)}, optionally '
        "as CAMERA:GROUP (e.g. 'cam0:pose')"
    )


def parse_fix(text: str, camera_names: Sequence[str], *, where: str = '--fix') -> FixSpec:
    """Parse ``intrinsics,distortion,cam0:pose`` against a rig's cameras.

    Args:
        text: comma-separated entries ``GROUP``, ``PARAM``, ``CAMERA:GROUP`` or
            ``CAMERA:PARAM`` (spaces around entries are ignored; empty = nothing).
        camera_names: the rig's cameras.
        where: the option or key named in errors.

    Raises:
        ConfigError: an unknown group or parameter, or a camera not in the rig (both
            named with the entry).
    """
    everywhere: set[str] = set()
    per_camera: set[tuple[str, str]] = set()
    names = list(camera_names)
    for raw in text.split(','):
        entry = raw.strip()
        if not entry:
            continue
        if ':' in entry:
            cam, _, word = entry.rpartition(':')
            cam = cam.strip()
            if cam not in names:
                raise ConfigError(
                    f'{where}: camera {cam!r} in {entry!r} is not in the rig {names}'
                )
            per_camera.update((cam, p) for p in _params(word.strip(), f'{where} {entry!r}'))
        else:
            everywhere.update(_params(entry, f'{where} {entry!r}'))
    per_camera = {(c, p) for c, p in per_camera if p not in everywhere}
    return FixSpec(frozenset(everywhere), frozenset(per_camera))
