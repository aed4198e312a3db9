"""The interfaces of msg_defs/ (and the tf2_msgs/TFMessage the calibrator publishes).

Every message and service imports, has exactly the agreed fields, and survives a CDR
round trip with every field set to a non-default value. The type hashes are pinned: a
change to a definition changes them, and other components code against these types, so
update the tables here only on purpose.
"""

from __future__ import annotations

import importlib
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('mocap_calib_msgs', reason='mocap_calib_msgs not built (./run setup)')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

MESSAGES = {
    'MarkerObservations': {
        'header': 'std_msgs/Header', 'camera_name': 'string', 'frame_index': 'uint64',
        'u_px': 'sequence<double>', 'v_px': 'sequence<double>',
        'size_px': 'sequence<float>', 'intensity': 'sequence<float>',
        'image_width': 'uint32', 'image_height': 'uint32',
    },
    'MatchedMarker': {
        'track_id': 'uint32', 'camera_indices': 'sequence<uint16>',
        'u_px': 'sequence<double>', 'v_px': 'sequence<double>', 'filled': 'sequence<boolean>',
        'position_mm': 'geometry_msgs/Point', 'position_valid': 'boolean',
        'reprojection_rms_px': 'double',
    },
    'MatchedFrame': {
        'header': 'std_msgs/Header', 'frame_index': 'uint64',
        'camera_names': 'sequence<string>',
        'markers': 'sequence<mocap_calib_msgs/MatchedMarker>',
        'blobs_total': 'uint32', 'blobs_used': 'uint32', 'blobs_dropped_ghost': 'uint32',
        'blobs_dropped_merged': 'uint32', 'blobs_dropped_unmatched': 'uint32',
        'wand_valid': 'boolean',
    },
    'ErrorStatistic': {
        'name': 'string', 'unit': 'string', 'mean': 'double', 'sd': 'double',
        'min': 'double', 'max': 'double', 'count': 'uint32',
    },
    'CameraCalibration': {
        'name': 'string', 'image_width': 'uint32', 'image_height': 'uint32',
        'camera_matrix': 'double[9]', 'distortion_model': 'string',
        'distortion_coefficients': 'sequence<double>', 'rotation_cw': 'double[9]',
        'translation_cw_mm': 'double[3]', 'reprojection_rms_px': 'double',
        'sample_count': 'uint32', 'coverage_fraction': 'float',
    },
    'RigCalibration': {
        'header': 'std_msgs/Header', 'calibration_id': 'string', 'method': 'string',
        'cameras': 'sequence<mocap_calib_msgs/CameraCalibration>',
        'errors': 'sequence<mocap_calib_msgs/ErrorStatistic>',
        'gates_passed': 'boolean', 'message': 'string',
    },
    'CalibrationStatus': {
        'header': 'std_msgs/Header', 'state': 'uint8', 'state_name': 'string',
        'mode': 'string', 'camera_names': 'sequence<string>',
        'static_marker_counts': 'sequence<uint32>', 'wand_sample_counts': 'sequence<uint32>',
        'coverage_fraction': 'sequence<float>', 'coverage_cols': 'uint16',
        'coverage_rows': 'uint16', 'coverage_cells': 'sequence<uint32>',
        'min_samples_per_camera': 'uint32', 'min_coverage': 'float', 'wand_frames': 'uint32',
        'wand_frames_target': 'uint32', 'progress': 'float',
        'live_wand_length_error_mm': 'double',
        'last_errors': 'sequence<mocap_calib_msgs/ErrorStatistic>', 'message': 'string',
        'frames_received': 'sequence<uint64>', 'frames_dropped': 'sequence<uint64>',
        'frames_late': 'sequence<uint64>', 'stall': 'string',
    },
    'StreamProgress': {
        'header': 'std_msgs/Header', 'node': 'string', 'input_topics': 'sequence<string>',
        'input_received': 'sequence<uint64>', 'output_topics': 'sequence<string>',
        'output_sent': 'sequence<uint64>', 'rig_stamp_ns': 'int64',
        'camera_names': 'sequence<string>', 'frames_received': 'sequence<uint64>',
        'frames_dropped': 'sequence<uint64>', 'frames_late': 'sequence<uint64>',
        'frames_missing': 'sequence<uint64>', 'last_received_ns': 'sequence<int64>',
    },
}  # fmt: skip

SERVICES = {
    'StartCalibration': (
        {'mode': 'string', 'wand_length_mm': 'double', 'target_wand_frames': 'uint32',
         'method': 'string'},
        {'success': 'boolean', 'message': 'string', 'calibration_id': 'string'},
    ),
    'CancelCalibration': ({}, {'success': 'boolean', 'message': 'string'}),
}  # fmt: skip

TYPE_HASHES = {
    'mocap_calib_msgs/msg/CalibrationStatus':
        'RIHS01_be7498eb824a0d893c5404848deb170c2b4c9ca57166bff04d5438ba52de024c',
    'mocap_calib_msgs/msg/CameraCalibration':
        'RIHS01_5a50e21f1d9ee3ca0829c7d375e0f45a642aed90bda58bf44cc0596d5b270f4c',
    'mocap_calib_msgs/msg/ErrorStatistic':
        'RIHS01_569b8c739acf4c0edcf118edafdf8184e8c62f5c023724869aa1e8ed9b14f508',
    'mocap_calib_msgs/msg/MarkerObservations':
        'RIHS01_6c24d46e06e7154ecfa0b4637540db063aef10748645c7ac7bd275fbea9fb0b9',
    'mocap_calib_msgs/msg/MatchedFrame':
        'RIHS01_7c9817bc3eb8f6db28f5645fc01d6d58bfa16f1ae1862f26ad4460b910e85c4f',
    'mocap_calib_msgs/msg/MatchedMarker':
        'RIHS01_14035ba729a3835ef72fc9ddfa351243e145a36a7c5a5dd5da14d43cda5ba051',
    'mocap_calib_msgs/msg/RigCalibration':
        'RIHS01_1fe14bdcc6c148232c7cc3c2823a7ef28496b70e6a5463cfd57d70f5de77b866',
    'mocap_calib_msgs/msg/StreamProgress':
        'RIHS01_b81f3e0a93dba309bb6727bd7dd2b716deacf15c762eab178f99dfb04512424d',
    'mocap_calib_msgs/srv/CancelCalibration':
        'RIHS01_c671565fa12a90bd82b784a5e3041e91e8fc5dcb1e61b36d63bbee162afebc7e',
    'mocap_calib_msgs/srv/StartCalibration':
        'RIHS01_177d11b3c63413cda02b7207ad992367f9641ec1d09fcb66bf40d7903c86d623',
    # Upstream ROS 2 Jazzy tf2_msgs: the venv stand-in must match it exactly.
    'tf2_msgs/msg/TFMessage':
        'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087',
}  # fmt: skip


def _interface(package: str, kind: str, name: str) -> Any:
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def _sample_value(type_name: str, seed: int) -> Any:
    """A non-default value of the rosidl type ``type_name`` (as in get_fields_and_field_types)."""
    if match := re.fullmatch(r'sequence<(.+?)(?:, \d+)?>', type_name):
        return [_sample_value(match.group(1), seed + i) for i in range(2)]
    if match := re.fullmatch(r'(.+)\[(\d+)\]', type_name):
        return [_sample_value(match.group(1), seed + i) for i in range(int(match.group(2)))]
    base = re.sub(r'<=\d+$', '', type_name)
    if base == 'boolean':
        return True
    if base in ('float', 'double'):
        return 0.25 + seed
    if base == 'octet':
        return bytes([seed % 256])
    if base == 'string':
        return f's{seed}'
    if re.fullmatch(r'u?int(8|16|32|64)', base):
        return seed % 100 + 1
    package, name = base.split('/')
    return _filled(_interface(package, 'msg', name), seed)


def _filled(cls: Any, seed: int = 1) -> Any:
    """An instance of message class ``cls`` with every field set to a non-default value."""
    msg = cls()
    for i, (field, type_name) in enumerate(cls.get_fields_and_field_types().items()):
        setattr(msg, field, _sample_value(type_name, seed + 3 * i))
    return msg


@pytest.mark.parametrize('name', sorted(MESSAGES))
def test_message_fields(name: str) -> None:
    cls = _interface('mocap_calib_msgs', 'msg', name)
    assert cls.get_fields_and_field_types() == MESSAGES[name]


@pytest.mark.parametrize('name', sorted(SERVICES))
def test_service_fields(name: str) -> None:
    srv = _interface('mocap_calib_msgs', 'srv', name)
    request, response = SERVICES[name]
    assert srv.Request.get_fields_and_field_types() == request
    assert srv.Response.get_fields_and_field_types() == response


def _round_trip(cls: Any) -> None:
    for msg in (cls(), _filled(cls)):
        data = serialize_message(msg)
        assert isinstance(data, bytes) and data
        assert deserialize_message(data, cls) == msg


@pytest.mark.parametrize('name', sorted(MESSAGES))
def test_message_round_trip(name: str) -> None:
    _round_trip(_interface('mocap_calib_msgs', 'msg', name))


@pytest.mark.parametrize('name', sorted(SERVICES))
def test_service_round_trip(name: str) -> None:
    srv = _interface('mocap_calib_msgs', 'srv', name)
    _round_trip(srv.Request)
    _round_trip(srv.Response)


def test_filled_sample_differs_from_default() -> None:
    cls = _interface('mocap_calib_msgs', 'msg', 'MatchedFrame')
    msg = _filled(cls)
    assert msg != cls()
    assert len(msg.markers) == 2 and msg.markers[0].position_mm.x != 0.0


def test_constants() -> None:
    from mocap_calib_msgs.msg import CalibrationStatus as Status
    from mocap_calib_msgs.srv import StartCalibration

    states = [
        Status.STATE_IDLE, Status.STATE_CAPTURING_STATIC, Status.STATE_STATIC_CALIBRATED,
        Status.STATE_COLLECTING_WAND, Status.STATE_OPTIMISING, Status.STATE_VALIDATED,
        Status.STATE_PUBLISHED, Status.STATE_FAILED,
    ]  # fmt: skip
    assert states == list(range(8))
    request = StartCalibration.Request
    assert (request.MODE_FULL, request.MODE_REFINE, request.MODE_STATIC_ONLY) == (
        'full',
        'refine',
        'static-only',
    )


def test_tf2_msgs_tfmessage_exists() -> None:
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    assert TFMessage.get_fields_and_field_types() == {
        'transforms': 'sequence<geometry_msgs/TransformStamped>'
    }
    msg = TFMessage(transforms=[TransformStamped(child_frame_id='cam0')])
    msg.transforms[0].header.frame_id = 'world'
    msg.transforms[0].transform.translation.x = 0.5
    msg.transforms[0].transform.rotation.w = 1.0
    assert deserialize_message(serialize_message(msg), TFMessage) == msg


def _share_dir(package: str) -> Path:
    if os.environ.get('AMENT_PREFIX_PATH'):
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(package))
    return Path(sys.prefix) / 'share' / package  # a venv without the ./run environment


@pytest.mark.parametrize('type_name', sorted(TYPE_HASHES))
def test_type_hash_is_pinned(type_name: str) -> None:
    package, kind, name = type_name.split('/')
    description = _share_dir(package) / kind / f'{name}.json'
    hashes = json.loads(description.read_text(encoding='utf-8'))['type_hashes']
    assert hashes[0]['type_name'] == type_name
    assert hashes[0]['hash_string'] == TYPE_HASHES[type_name], (
        f'{type_name} changed its definition (type hash {hashes[0]["hash_string"]}); '
        'if on purpose, update TYPE_HASHES and tell the other components'
    )


def test_publish_and_receive_in_private_context(ros_context: Any, spin_until: Any) -> None:
    """A transient-local RigCalibration reaches a late subscriber (as /mocap/rig must)."""
    import rclpy
    from mocap_calib_msgs.msg import RigCalibration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    node = rclpy.create_node('test_msgs_rig', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        sent = _filled(RigCalibration)
        node.create_publisher(RigCalibration, 'test_msgs/rig', qos).publish(sent)
        received: list[Any] = []
        node.create_subscription(RigCalibration, 'test_msgs/rig', received.append, qos)
        assert spin_until(executor, lambda: bool(received), timeout_s=10.0), 'nothing received'
        assert received[0] == sent
    finally:
        executor.shutdown()
        node.destroy_node()
