"""Per-camera image sizes: given per camera, for all cameras, or inferred from the data.

The image size enters the calibration (the refinement starts the principal point at the
image centre) and every camera_info (``width``, ``height``). A size is taken, in order,
from what the user named for that camera (``--cameras cameras.yaml``, ``--image-size
cam0=1280x800``), from a size given for every camera (``--image-size 1280x800``), from
the recording (a bag's ``sensor_msgs/CameraInfo``); only a camera without any of these
gets an inferred size: the smallest common sensor size (:data:`COMMON_SIZES_PX`) that
holds every observation of the cameras without a size (one size for all of them: a rig
usually has one camera model), with a warning that names the cameras and the size. It
used to be a silent 1280x1024, which gave a 1280x800 camera a wrong ``image_height``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.observations import Observations

__all__ = [
    'COMMON_SIZES_PX',
    'ImageSizes',
    'parse_size',
    'parse_image_size_option',
    'infer_image_size',
    'resolve_image_sizes',
    'check_inside',
]

COMMON_SIZES_PX: tuple[tuple[int, int], ...] = tuple(
    sorted(
        [
            (640, 480), (752, 480), (800, 600), (1024, 768), (1280, 720), (1280, 800),
            (1280, 960), (1280, 1024), (1440, 1080), (1600, 1200), (1920, 1080),
            (1920, 1200), (2048, 1088), (2048, 1536), (2448, 2048), (2560, 2048),
            (3840, 2160), (4096, 2160), (4096, 3000), (5120, 5120),
        ],
        key=lambda s: (s[0] * s[1], s),
    )
)  # fmt: skip
"""Sensor sizes (width, height) of common machine-vision and motion-capture cameras."""

_SIZE = re.compile(r'^\s*(\d+)\s*[xX]\s*(\d+)\s*$')


@dataclass(frozen=True, slots=True)
class ImageSizes:
    """The resolved size of every camera.

    Attributes:
        sizes_px: (width, height) per camera, in the cameras' order.
        source: per camera where its size came from (``'given'``, ``'all'``,
            ``'recording'`` or ``'inferred'``).
        warning: what was inferred and from what, or '' when nothing was.
    """

    sizes_px: tuple[tuple[int, int], ...]
    source: tuple[str, ...]
    warning: str


def parse_size(text: str, *, what: str = 'image size') -> tuple[int, int]:
    """``'1280x800'`` -> (1280, 800); ConfigError naming ``what`` otherwise."""
    m = _SIZE.match(text)
    if not m:
        raise ConfigError(f'{what}: expected WIDTHxHEIGHT, e.g. 1280x1024, got {text!r}')
    w, h = int(m.group(1)), int(m.group(2))
    if w <= 0 or h <= 0:
        raise ConfigError(f'{what}: the size must be positive, got {text!r}')
    return w, h


def parse_image_size_option(
    text: str,
) -> tuple[tuple[int, int] | None, dict[str, tuple[int, int]]]:
    """``--image-size``: ``WxH`` for every camera, or ``cam0=WxH,cam1=WxH,...``.

    Returns:
        (the size of every camera or None, per-camera sizes).

    Raises:
        ConfigError: a malformed entry or a camera named twice.
    """
    if '=' not in text:
        return parse_size(text, what='--image-size'), {}
    per: dict[str, tuple[int, int]] = {}
    for item in text.split(','):
        name, sep, size = item.partition('=')
        name = name.strip()
        if not sep or not name:
            raise ConfigError(f'--image-size: expected CAMERA=WIDTHxHEIGHT, got {item!r}')
        if name in per:
            raise ConfigError(f'--image-size: camera {name!r} given twice')
        per[name] = parse_size(size, what=f'--image-size {name}')
    return None, per


def infer_image_size(
    observations: Sequence[Observations], cameras: Sequence[int]
) -> tuple[int, int]:
    """The smallest of :data:`COMMON_SIZES_PX` that holds every blob of ``cameras``.

    Args:
        observations: takes with the same camera list.
        cameras: indices of the cameras to size together.

    Raises:
        ObservationError: no blob of those cameras, or blobs beyond every common size.
    """
    sel = [o.uv_px[np.isin(o.cam_idx, cameras)] for o in observations]
    uv = np.concatenate(sel) if sel else np.zeros((0, 2))
    if uv.shape[0] == 0:
        raise ObservationError('cannot infer an image size: the cameras have no observation')
    umax, vmax = (float(x) for x in uv.max(axis=0))
    for w, h in COMMON_SIZES_PX:
        if umax <= w - 0.5 and vmax <= h - 0.5:
            return w, h
    raise ObservationError(
        f'cannot infer an image size: blobs reach ({umax:.1f}, {vmax:.1f}) px, beyond every '
        'common sensor size; give --image-size'
    )


def resolve_image_sizes(
    camera_names: Sequence[str],
    *,
    per_camera: Mapping[str, tuple[int, int]] | None = None,
    every_camera: tuple[int, int] | None = None,
    recording: Mapping[str, tuple[int, int]] | None = None,
    observations: Sequence[Observations] = (),
    strict_names: bool = True,
) -> ImageSizes:
    """Every camera's size, by the precedence of the module docstring.

    Args:
        camera_names: the cameras, in order.
        per_camera: sizes the user named per camera (a cameras file, ``cam=WxH``).
        every_camera: one size the user gave for every camera.
        recording: sizes from the recording (a bag's CameraInfo).
        observations: takes of these cameras, to infer a size from.
        strict_names: a ``per_camera`` name that is no camera is refused (a typo).

    Raises:
        ConfigError: a named camera that is not in ``camera_names``.
        ObservationError: a size to infer without observations.
    """
    per = dict(per_camera or {})
    rec = dict(recording or {})
    if strict_names:
        unknown = [n for n in per if n not in camera_names]
        if unknown:
            raise ConfigError(
                f'image sizes given for {unknown}, which are not cameras of the data '
                f'{list(camera_names)}'
            )
    sizes: list[tuple[int, int] | None] = []
    source: list[str] = []
    for name in camera_names:
        if name in per:
            sizes.append(per[name])
            source.append('given')
        elif every_camera is not None:
            sizes.append(every_camera)
            source.append('all')
        elif name in rec:
            sizes.append(rec[name])
            source.append('recording')
        else:
            sizes.append(None)
            source.append('inferred')
    missing = [i for i, s in enumerate(sizes) if s is None]
    warning = ''
    if missing:
        w, h = infer_image_size(observations, missing)
        for i in missing:
            sizes[i] = (w, h)
        names = ', '.join(camera_names[i] for i in missing)
        warning = (
            f'image size of {names} not given: {w}x{h} inferred (the smallest common sensor '
            'size that holds their blobs); it sets the principal-point start and the '
            'camera_info size: give --cameras FILE or --image-size [CAM=]WxH if it is not that'
        )
    out = tuple(s for s in sizes if s is not None)
    return ImageSizes(out, tuple(source), warning)


def check_inside(obs: Observations, sizes_px: Sequence[tuple[int, int]], *, source: str) -> None:
    """Refuse a blob outside its camera's image (a bag's take has no line to name).

    Args:
        obs: the take.
        sizes_px: (width, height) per camera of ``obs``.
        source: the take, for the message (e.g. ``'bag.mcap: take wand'``).

    Raises:
        ObservationError: naming the source, camera, frame and pixel.
    """
    if not len(obs):
        return
    wh = np.asarray(sizes_px, dtype=np.float64)[obs.cam_idx]
    bad = np.flatnonzero(np.any(obs.uv_px < -0.5, axis=1) | np.any(obs.uv_px > wh - 0.5, axis=1))
    if bad.size:
        i = int(bad[0])
        c = int(obs.cam_idx[i])
        w, h = sizes_px[c]
        u, v = obs.uv_px[i]
        raise ObservationError(
            f'{source}: camera {obs.camera_names[c]!r}, frame {int(obs.frame[i])}: pixel '
            f'({u:g}, {v:g}) outside its {w}x{h} image ({bad.size} such blobs)'
        )
