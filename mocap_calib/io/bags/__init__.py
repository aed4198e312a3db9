"""rosbag2 MCAP bags: format, reader, writer and session bags (takes to observations)."""

from __future__ import annotations

from mocap_calib.io.bags.format import (
    CAMERA_INFO_TYPE,
    IMAGE_TYPE,
    INFINITE_DURATION,
    MARKERS_TYPE,
    MCAP_MAGIC,
    METADATA_VERSION,
    SESSION_START_NS,
    TAKE_FORMAT,
    TAKES_TOPIC,
    TAKES_TYPE,
    BagInfo,
    BagMessage,
    QosSpec,
    TopicInfo,
    camera_info_topic,
    image_topic,
    markers_topic,
)
from mocap_calib.io.bags.reader import (
    BagReader,
    bag_info,
    iter_messages,
)
from mocap_calib.io.bags.session import (
    ImageDetector,
    TakeRecord,
    ValidationTake,
    read_session_bag,
    take_records,
    take_wand_length_mm,
    validation_takes,
)
from mocap_calib.io.bags.writer import (
    BagWriter,
    recover_bag,
)

__all__ = [
    'METADATA_VERSION',
    'MCAP_MAGIC',
    'INFINITE_DURATION',
    'MARKERS_TYPE',
    'IMAGE_TYPE',
    'CAMERA_INFO_TYPE',
    'TAKES_TYPE',
    'TAKES_TOPIC',
    'TAKE_FORMAT',
    'SESSION_START_NS',
    'markers_topic',
    'image_topic',
    'camera_info_topic',
    'QosSpec',
    'TopicInfo',
    'BagInfo',
    'BagMessage',
    'BagReader',
    'iter_messages',
    'bag_info',
    'TakeRecord',
    'take_records',
    'ImageDetector',
    'read_session_bag',
    'ValidationTake',
    'take_wand_length_mm',
    'validation_takes',
    'BagWriter',
    'recover_bag',
]
