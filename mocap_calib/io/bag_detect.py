"""Detection over the image topics of a bag: ``sensor_msgs/Image`` -> the CSV contract."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mocap_calib.core.detection.config import DetectorConfig
from mocap_calib.core.detection.detector import detect_markers
from mocap_calib.core.detection.tracked import TrackState, track_markers
from mocap_calib.core.errors import BagError, MocapCalibError, ObservationError
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.io.bags.format import CAMERA_INFO_TYPE, IMAGE_TYPE
from mocap_calib.io.bags.reader import bag_info, iter_messages
from mocap_calib.io.bags.sizes import first_sensor_geometries
from mocap_calib.io.messages import (
    camera_info_topic_of,
    camera_of_topic,
    check_image_geometry,
    image_from_msg,
    sensor_geometry_from_camera_info,
    stamp_to_ns,
)

__all__ = ['IMAGE_TYPE', 'detect_bag']


def detect_bag(
    path: Path,
    config: DetectorConfig,
    *,
    topics: Sequence[str] | None = None,
) -> Observations:
    """Run the detector over every image topic (or ``topics``) of a bag.

    Frames are numbered from 0 in stamp order over every image read, with or without
    blobs (an empty frame keeps its number, so the numbers stay those of the recording);
    images of different cameras with the same header stamp get the same frame number.
    Reading streams: memory holds only centroids. When the bag has the driver's
    ``camera_info`` beside an image topic (``/mocap/cam0/camera_info`` beside
    ``/mocap/cam0/image_raw``), each image is read with the camera_info last recorded
    before it (the first one for the images before it: a driver publishes the image,
    then its camera_info): centroids come out in sensor pixels (binning and region of interest
    undone, see :class:`~mocap_calib.io.messages.SensorGeometry`).

    Raises:
        BagError: no image topics, a requested topic that is not an image topic, or two
            topics that give the same camera name; names the bag and topics.
        ObservationError: an image that cannot be decoded, or whose size is not the one
            its camera_info announces, naming topic and stamp.
    """
    info = bag_info(path, allow_empty=False)
    image_topics = [t.name for t in info.topics if t.msgtype == IMAGE_TYPE]
    if topics:
        for t in topics:
            if t not in image_topics:
                raise BagError(
                    f'{path}: topic {t!r} is not an image topic of the bag (image topics: '
                    f'{image_topics})'
                )
        image_topics = list(topics)
    if not image_topics:
        raise BagError(f'{path}: no {IMAGE_TYPE} topics')
    cameras = [camera_of_topic(t) for t in image_topics]
    for i, name in enumerate(cameras):
        if name in cameras[:i]:
            raise BagError(
                f'{path}: topics {image_topics[cameras.index(name)]!r} and {image_topics[i]!r}'
                f' both give camera {name!r}; choose one with --topics'
            )
    info_topics = {t.name for t in info.topics if t.msgtype == CAMERA_INFO_TYPE}
    infos = {
        camera_info_topic_of(t): i
        for i, t in enumerate(image_topics)
        if camera_info_topic_of(t) in info_topics
    }
    geometry = first_sensor_geometries(path, infos)
    tracks: dict[str, TrackState | None] = dict.fromkeys(image_topics)
    frame_stamps: set[int] = set()
    stamps: list[int] = []
    cams: list[int] = []
    uvs: list[np.ndarray] = []
    for message in iter_messages(path, [*image_topics, *infos]):
        msg = message.message
        stamp = stamp_to_ns(msg.header.stamp)
        where = f'{path}: {message.topic} at stamp {stamp} ns'
        if message.topic in infos:
            geometry[infos[message.topic]] = sensor_geometry_from_camera_info(msg, where=where)
            continue
        c = image_topics.index(message.topic)
        geo = geometry.get(c)
        if geo is not None:
            check_image_geometry(geo, int(msg.width), int(msg.height), where=where)
        try:
            image = image_from_msg(msg)
            if config.mode == 'tracked':  # each topic's blobs followed from frame to frame
                det, tracks[message.topic] = track_markers(
                    image, config, tracks[message.topic], encoding=str(msg.encoding)
                )
            else:
                det = detect_markers(image, config, encoding=str(msg.encoding))
        except MocapCalibError as err:
            raise ObservationError(f'{where}: {err}') from err
        uv = det.uv_px if geo is None else geo.to_sensor_px(det.uv_px)
        frame_stamps.add(stamp)
        stamps.extend([stamp] * uv.shape[0])
        cams.extend([c] * uv.shape[0])
        uvs.append(uv)
    if not stamps:
        return Observations.empty(cameras)
    ordered = np.array(sorted(frame_stamps), dtype=np.int64)
    frame = np.searchsorted(ordered, np.array(stamps, dtype=np.int64))
    return Observations(
        tuple(cameras),
        frame.astype(np.int64),
        np.array(cams, dtype=np.int64),
        np.concatenate(uvs),
        np.full(frame.size, UNLABELLED, dtype=np.int64),
    ).sorted()
