"""Image buffers to grey arrays: encodings mono8/mono16/bgr8/rgb8, strides, byte order."""

from __future__ import annotations

import sys
from typing import Any, Final, cast

import cv2
import numpy as np
import numpy.typing as npt

from mocap_calib.core.detection.config import _ENCODING_LAYOUT, ENCODINGS, GrayImage
from mocap_calib.core.errors import ObservationError

__all__ = ['image_from_buffer', 'to_gray']


# --------------------------------------------------------------------------- encodings


#: Whether this machine stores multi-byte pixels big-endian.
_BIG_ENDIAN_HOST: Final = sys.byteorder == 'big'


def image_from_buffer(
    data: bytes | bytearray | memoryview | npt.NDArray[np.uint8],
    *,
    encoding: str,
    width: int,
    height: int,
    step: int | None = None,
    is_bigendian: bool = False,
) -> npt.NDArray[Any]:
    """View a sensor_msgs/Image-style buffer as an array (no copy unless byte-swapped).

    Args:
        data: Raw row-major pixel bytes.
        encoding: One of :data:`ENCODINGS`.
        width: Pixels per row.
        height: Rows.
        step: Bytes per row including padding; defaults to the packed row length.
        is_bigendian: Byte order of mono16 data.

    Returns:
        ``(height, width)`` uint8/uint16 or ``(height, width, 3)`` uint8 array.

    Raises:
        ObservationError: Unknown encoding, or a buffer too short for the geometry.
    """
    dtype, channels = _layout(encoding)
    itemsize = np.dtype(dtype).itemsize
    row = width * channels * itemsize
    step = row if step is None else step
    if width <= 0 or height <= 0 or step < row:
        raise ObservationError(
            f'image {encoding!r}: bad geometry width={width} '
            f'height={height} step={step} (packed row is {row} bytes)'
        )
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size < step * (height - 1) + row:
        raise ObservationError(
            f'image {encoding!r}: {buf.size} bytes, need '
            f'{step * (height - 1) + row} for {width}x{height} step {step}'
        )
    shape = (height, width) if channels == 1 else (height, width, channels)
    if step == row and (itemsize == 1 or is_bigendian == _BIG_ENDIAN_HOST):
        # packed rows in this machine's byte order (the usual message): a view, made
        # without as_strided (its array-interface object costs more than the view)
        return buf[: row * height].view(dtype).reshape(shape)
    rows = np.lib.stride_tricks.as_strided(buf, shape=(height, row), strides=(step, 1))
    typed = np.dtype(dtype).newbyteorder('>' if is_bigendian else '<')
    image = np.ascontiguousarray(rows).view(typed).reshape(shape)
    return image.astype(dtype, copy=False)  # native byte order; copies only if swapped


def _layout(encoding: str) -> tuple[type[np.generic], int]:
    try:
        return _ENCODING_LAYOUT[encoding]
    except (KeyError, TypeError):
        raise ObservationError(
            f'unsupported image encoding {encoding!r} (supported: {", ".join(ENCODINGS)})'
        ) from None


def to_gray(image: npt.NDArray[Any], encoding: str | None = None) -> GrayImage:
    """Return the single-channel image the detector works on.

    Args:
        image: ``(H, W)`` uint8 / uint16, or ``(H, W, 3)`` uint8.
        encoding: ``'mono8'``, ``'mono16'``, ``'bgr8'`` or ``'rgb8'``; required for
            3-channel images, checked against the array otherwise.

    Returns:
        ``(H, W)`` uint8 or uint16 (the input itself for mono images).

    Raises:
        ObservationError: Unknown encoding, or an array that does not match it.
    """
    if not isinstance(image, np.ndarray):
        raise ObservationError(f'image must be a numpy array, got {type(image).__name__}')
    if encoding is None:
        if image.ndim == 2 and image.dtype == np.uint8:
            encoding = 'mono8'
        elif image.ndim == 2 and image.dtype == np.uint16:
            encoding = 'mono16'
        elif image.ndim == 3:
            raise ObservationError(
                f"{image.shape} {image.dtype} image: pass its encoding ('bgr8' or 'rgb8')"
            )
        else:
            raise ObservationError(
                f'unsupported image: shape {image.shape}, dtype '
                f'{image.dtype} (expected mono8, mono16, bgr8 or rgb8)'
            )
    dtype, channels = _layout(encoding)
    shape_ok = image.ndim == 2 if channels == 1 else (image.ndim == 3 and image.shape[2] == 3)
    if image.dtype != dtype or not shape_ok or image.size == 0:
        raise ObservationError(
            f'image {encoding!r}: expected {np.dtype(dtype).name} with '
            f'{channels} channel(s), got shape {image.shape} dtype '
            f'{image.dtype}'
        )
    if image.strides[-1] != image.itemsize * channels or min(image.strides) < 0:
        image = np.ascontiguousarray(image)  # OpenCV needs rows of adjacent pixels
    if channels == 3:
        code = cv2.COLOR_BGR2GRAY if encoding == 'bgr8' else cv2.COLOR_RGB2GRAY
        return cast(GrayImage, cv2.cvtColor(image, code))
    return cast(GrayImage, image)
