"""Camera image sizes recorded in a bag: ``sensor_msgs/CameraInfo`` (else ``Image``).

The camera of a topic is its namespace (``/mocap/cam0/camera_info`` and
``/cam0/image_raw`` -> ``cam0``), as the detector names the cameras of image topics. Only
the first message of each topic is read; a ``CameraInfo`` wins over an ``Image`` of the
same camera (it is the driver's statement of the calibrated size).
"""

from __future__ import annotations

from collections.abc import Mapping
from contextlib import closing
from pathlib import Path
from typing import TypeVar

from mocap_calib.io.bags.format import CAMERA_INFO_TYPE, IMAGE_TYPE
from mocap_calib.io.bags.reader import BagReader, iter_messages
from mocap_calib.io.messages import SensorGeometry, sensor_geometry_from_camera_info, stamp_to_ns

__all__ = ['CAMERA_INFO_TYPE', 'IMAGE_TYPE', 'recording_image_sizes', 'first_sensor_geometries']

K = TypeVar('K')


def _camera_of(topic: str) -> str:
    parts = [p for p in topic.split('/') if p]
    return parts[-2] if len(parts) >= 2 else parts[0]


def recording_image_sizes(bag: Path) -> dict[str, tuple[int, int]]:
    """Camera name -> (width, height) px from the bag's CameraInfo / Image topics.

    Raises:
        BagError: the bag cannot be read (see :class:`~mocap_calib.io.bags.BagReader`).
    """
    with BagReader(bag) as reader:
        topics = {
            t.name: t.msgtype
            for t in reader.info.topics
            if t.msgtype in (CAMERA_INFO_TYPE, IMAGE_TYPE) and t.message_count
        }
        if not topics:
            return {}
        info: dict[str, tuple[int, int]] = {}
        image: dict[str, tuple[int, int]] = {}
        pending = set(topics)
        for m in reader.messages(sorted(topics)):
            if m.topic not in pending:
                continue
            pending.discard(m.topic)
            size = (int(m.message.width), int(m.message.height))
            if size[0] > 0 and size[1] > 0:
                (info if m.msgtype == CAMERA_INFO_TYPE else image)[_camera_of(m.topic)] = size
            if not pending:
                break
    return {**image, **info}


def first_sensor_geometries(bag: Path, topics: Mapping[str, K]) -> dict[K, SensorGeometry | None]:
    """The :class:`SensorGeometry` of the first message of each camera_info topic.

    Args:
        bag: the bag.
        topics: camera_info topic -> the key it is returned under (a camera).

    Raises:
        BagError: the bag cannot be read.
        ObservationError: a camera_info whose region of interest leaves its sensor.
    """
    out: dict[K, SensorGeometry | None] = {}
    if not topics:
        return out
    with closing(iter_messages(bag, list(topics))) as messages:
        for m in messages:
            key = topics[m.topic]
            if key not in out:
                where = f'{bag}: {m.topic} at stamp {stamp_to_ns(m.message.header.stamp)} ns'
                out[key] = sensor_geometry_from_camera_info(m.message, where=where)
            if len(out) == len(topics):
                break
    return out
