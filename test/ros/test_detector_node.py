"""Detector node in-process: rendered images in, marker observations out."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('mocap_calib_msgs.msg')

from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from mocap_calib.io import messages  # noqa: E402
from mocap_calib.lab.render import render_frame  # noqa: E402
from mocap_calib.ros import conversions as conv  # noqa: E402
from mocap_calib.ros.detector_node import DetectorNode  # noqa: E402

CAMS = ['cam0', 'cam1']
PERIOD_NS = 8_333_333  # 120 Hz


class Harness:
    """The detector under test, a peer publishing images and collecting observations."""

    def __init__(self, context: Any, overrides: list[Parameter] | None = None) -> None:
        self.node = DetectorNode(
            context=context,
            parameter_overrides=[Parameter('cameras', value=CAMS), *(overrides or [])],
        )
        self.peer = rclpy.create_node('peer', context=context)
        self.pubs = {
            c: self.peer.create_publisher(Image, f'/mocap/{c}/image_raw', qos_profile_sensor_data)
            for c in CAMS
        }
        self.received: dict[str, list[Any]] = {c: [] for c in CAMS}
        for c in CAMS:
            self.peer.create_subscription(
                msgs.MarkerObservations, f'/mocap/{c}/markers', self.received[c].append, 1000
            )
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)
        self.ex.add_node(self.peer)

    def connected(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values()) and all(
            self.peer.count_publishers(f'/mocap/{c}/markers') > 0 for c in CAMS
        )

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.peer.destroy_node()


@pytest.fixture
def rig(ros_context: Any, spin_until: Callable[..., bool]) -> Iterator[Harness]:
    r = Harness(ros_context)
    assert spin_until(r.ex, r.connected, 10.0), 'detector and peer did not match'
    yield r
    r.close()


def _frame(
    rng: np.random.Generator,
    *,
    width: int = 640,
    height: int = 480,
    n: int = 3,
    dtype: type = np.uint8,
) -> tuple[np.ndarray, np.ndarray]:
    """A rendered frame with ``n`` discs at random, well separated centres."""
    uv = np.column_stack(
        [np.linspace(60, width - 60, n) + rng.uniform(-5, 5, n), rng.uniform(40, height - 40, n)]
    )
    peak = 200.0 if dtype == np.uint8 else 3000.0
    image = render_frame(
        uv,
        4.0,
        width=width,
        height=height,
        rng=rng,
        noise_sigma=2.0,
        peak=peak,
        dtype=dtype,
        background=20.0,
    )
    return uv, image


def _sorted(uv: np.ndarray) -> np.ndarray:
    return uv[np.argsort(uv[:, 0])]


def _uv(msg: Any) -> np.ndarray:
    return np.column_stack([msg.u_px, msg.v_px]) if len(msg.u_px) else np.zeros((0, 2))


def test_centroids_of_rendered_discs(rig: Harness, spin_until: Callable[..., bool]) -> None:
    rng = np.random.default_rng(1)
    cases = [
        ('cam0', 'mono8', np.uint8),
        ('cam1', 'mono16', np.uint16),
        ('cam0', 'bgr8', np.uint8),
        ('cam1', 'rgb8', np.uint8),
    ]
    for i, (cam, encoding, dtype) in enumerate(cases):
        truth, image = _frame(rng, dtype=dtype)
        if encoding in ('bgr8', 'rgb8'):
            image = np.repeat(image[..., None], 3, axis=2)
        before = len(rig.received[cam])
        stamp = 1_000_000_000 + i * PERIOD_NS
        rig.pubs[cam].publish(
            conv.image_msg(image, encoding=encoding, stamp_ns=stamp, frame_id=f'{cam}_optical')
        )
        assert spin_until(rig.ex, lambda c=cam, b=before: len(rig.received[c]) > b, 5.0)
        msg = rig.received[cam][-1]
        obs = messages.observation_from_msg(msg)
        assert obs.camera_name == cam and obs.stamp_ns == stamp
        assert msg.header.frame_id == f'{cam}_optical'
        assert (obs.width_px, obs.height_px) == (640, 480)
        assert obs.uv_px.shape == (3, 2), encoding
        err = np.abs(_sorted(obs.uv_px) - _sorted(truth))
        assert err.max() < 0.1, f'{encoding}: centroid error {err.max():.3f} px'
        assert np.all(np.abs(obs.size_px - 8.0) < 1.5)
        assert len(msg.intensity) == 3
    # Per-camera frame counters.
    assert [m.frame_index for m in rig.received['cam0']] == [0, 1]
    assert [m.frame_index for m in rig.received['cam1']] == [0, 1]


def test_wrong_encoding_and_size_change_keep_running(
    rig: Harness, spin_until: Callable[..., bool]
) -> None:
    rng = np.random.default_rng(2)
    bad = Image()
    bad.encoding, bad.width, bad.height, bad.step = '32FC1', 8, 4, 32
    bad.data = bytes(128)
    short = conv.image_msg(_frame(rng)[1], encoding='mono8', stamp_ns=5, frame_id='cam0')
    short.data = bytes(100)  # declared 640x480, far too short
    for _ in range(3):
        rig.pubs['cam0'].publish(bad)
    rig.pubs['cam0'].publish(short)
    assert spin_until(rig.ex, lambda: rig.node.counts['cam0']['received'] == 4, 5.0)
    refused = rig.node.counts['cam0']['refused']
    assert refused['encoding 32FC1'] == 3
    assert sum(refused.values()) == 4
    assert rig.received['cam0'] == []
    # Still working, and a new image size is handled.
    for i, (w, h) in enumerate([(640, 480), (320, 240), (640, 480)]):
        truth, image = _frame(rng, width=w, height=h, n=2)
        rig.pubs['cam0'].publish(
            conv.image_msg(image, encoding='mono8', stamp_ns=10 + i, frame_id='cam0')
        )
        assert spin_until(rig.ex, lambda n=i + 1: len(rig.received['cam0']) == n, 5.0)
        last = rig.received['cam0'][-1]
        assert (last.image_width, last.image_height) == (w, h)
        assert np.abs(_sorted(_uv(last)) - _sorted(truth)).max() < 0.1
    assert [m.frame_index for m in rig.received['cam0']] == [4, 5, 6]
    assert rig.node.counts['cam0']['published'] == 3
    # what a replay is paced by (/mocap/progress): every image taken, refused ones too
    taken, sent = rig.node._progress.counts()
    assert taken['/mocap/cam0/image_raw'] == 7 and sent['/mocap/cam0/markers'] == 3


def test_camera_info_binning_and_roi_give_sensor_pixels(
    rig: Harness, spin_until: Callable[..., bool]
) -> None:
    """The driver's camera_info beside the image topic: blobs in sensor pixels with the
    sensor's size (binning 2, a region at (100, 40)); an image of another size than it
    announces is published in its own pixels, not lost; cam0 without one is unchanged."""
    info = CameraInfo()
    info.width, info.height, info.binning_x, info.binning_y = 1280, 1024, 2, 2
    info.roi.x_offset, info.roi.y_offset, info.roi.width, info.roi.height = 100, 40, 640, 480
    pub = rig.peer.create_publisher(CameraInfo, '/mocap/cam1/camera_info', qos_profile_sensor_data)

    def has_info() -> bool:
        pub.publish(info)  # best effort: until the detector has one
        return rig.node.counts['cam1']['sensor'] is not None

    assert spin_until(rig.ex, has_info, 10.0)
    assert rig.node.counts['cam1']['sensor'].image_size_px == (320, 240)
    assert rig.node.counts['cam0']['sensor'] is None
    rng = np.random.default_rng(5)
    for i, (w, h) in enumerate([(320, 240), (640, 480)]):
        truth, image = _frame(rng, width=w, height=h, n=2)
        rig.pubs['cam1'].publish(conv.image_msg(image, encoding='mono8', stamp_ns=10 + i,
                                                frame_id='cam1_optical_frame'))  # fmt: skip
        assert spin_until(rig.ex, lambda n=i + 1: len(rig.received['cam1']) == n, 5.0)
        last = rig.received['cam1'][-1]
        if i == 0:  # image (u, v) -> sensor (2 u + 100, 2 v + 40)
            assert (last.image_width, last.image_height) == (1280, 1024)
            expected = truth * 2.0 + np.array([100.0, 40.0])
        else:  # 640x480 is not the 320x240 announced: image pixels, logged once
            assert (last.image_width, last.image_height) == (640, 480)
            expected = truth
        assert np.abs(_sorted(_uv(last)) - _sorted(expected)).max() < 0.2
    assert rig.node.counts['cam1']['published'] == 2


def test_parameters_are_validated(rig: Harness) -> None:
    node = rig.node
    (res,) = node.set_parameters([Parameter('min_area_px', value=-1.0)])
    assert not res.successful and 'out of range' in res.reason
    (res,) = node.set_parameters([Parameter('max_area_px', value=3.0)])
    assert not res.successful and 'min_area_px' in res.reason
    (res,) = node.set_parameters([Parameter('mode', value='magic')])
    assert not res.successful and "'mode'" in res.reason
    (res,) = node.set_parameters([Parameter('stride', value=2.5)])
    assert not res.successful  # wrong type
    (res,) = node.set_parameters([Parameter('cameras', value=['x'])])
    assert not res.successful and 'read-only' in res.reason
    assert node.get_parameter('min_area_px').value == 7.0
    res = node.set_parameters_atomically(
        [Parameter('min_area_px', value=20.0), Parameter('max_area_px', value=30.0)]
    )
    assert res.successful
    assert node.describe_parameter('mode').additional_constraints == 'one of: paper, fast, tracked'
    assert node.describe_parameter('min_area_px').description


def test_tracked_mode_follows_each_camera(rig: Harness, spin_until: Callable[..., bool]) -> None:
    """mode: tracked: the same centroids, full scans only on the first frames per camera."""
    (res,) = rig.node.set_parameters([Parameter('mode', value='tracked')])
    assert res.successful
    rng = np.random.default_rng(5)
    start = np.array([[100.0, 100.0], [300.0, 200.0], [500.0, 350.0]])
    for i in range(6):
        truth = start + i * np.array([1.5, -1.0])
        image = render_frame(
            truth, 4.0, width=640, height=480, rng=rng, noise_sigma=2.0, peak=200.0
        )
        for cam in ('cam0', 'cam1'):
            rig.pubs[cam].publish(
                conv.image_msg(image, encoding='mono8', stamp_ns=100 + i, frame_id=cam)
            )
        assert spin_until(rig.ex, lambda n=i + 1: min(map(len, rig.received.values())) == n, 5.0)
        for cam in ('cam0', 'cam1'):
            got = messages.observation_from_msg(rig.received[cam][-1]).uv_px
            assert np.abs(_sorted(got) - _sorted(truth)).max() < 0.1
    # frame 0 is a full scan; the other five tracked
    assert [rig.node.counts[c]['full_scans'] for c in ('cam0', 'cam1')] == [1, 1]


def test_bad_params_file_value_fails_at_start(ros_context: Any) -> None:
    with pytest.raises(Exception, match='min_circularity'):
        DetectorNode(
            context=ros_context, parameter_overrides=[Parameter('min_circularity', value=1.5)]
        )


def test_reflection_mask_is_learned(ros_context: Any, spin_until: Callable[..., bool]) -> None:
    from mocap_calib.lab.render import Reflection

    r = Harness(ros_context, [Parameter('reflection_mask_frames', value=3)])
    try:
        assert spin_until(r.ex, r.connected, 10.0)
        rng = np.random.default_rng(3)
        spot = Reflection(uv_px=(500.0, 100.0), radius_px=5.0, peak=220.0)
        marker = np.array([[200.0, 300.0]])
        for i in range(5):
            uv = np.zeros((0, 2)) if i < 3 else marker
            image = render_frame(
                uv, 4.0, width=640, height=480, rng=rng, noise_sigma=2.0, reflections=[spot]
            )
            r.pubs['cam0'].publish(
                conv.image_msg(image, encoding='mono8', stamp_ns=i, frame_id='cam0')
            )
            assert spin_until(r.ex, lambda n=i + 1: len(r.received['cam0']) == n, 5.0)
        first, last = _uv(r.received['cam0'][0]), _uv(r.received['cam0'][-1])
        assert np.abs(first - [500.0, 100.0]).max() < 0.1  # unmasked while learning
        assert np.abs(last - marker).max() < 0.1  # the reflection is masked afterwards
        assert r.node.counts['cam0']['masked']
    finally:
        r.close()


def test_throughput_two_cameras_1280x1024(rig: Harness, spin_until: Callable[..., bool]) -> None:
    """2 cameras x 120 frames of 1280x1024 mono8: free-running, then lock-step."""
    rng = np.random.default_rng(4)
    frames = []
    for _ in range(8):  # a few distinct frames, cycled
        truth, image = _frame(rng, width=1280, height=1024, n=2)
        frames.append((truth, image))
    n_frames = 120

    def image(i: int, cam: str, base_ns: int) -> Any:
        return conv.image_msg(
            frames[i % len(frames)][1],
            encoding='mono8',
            stamp_ns=base_ns + i * PERIOD_NS,
            frame_id=cam,
        )

    # Free-running: publish as fast as possible while another thread spins.
    messages = [(cam, image(i, cam, 10**9)) for i in range(n_frames) for cam in CAMS]
    stop = threading.Event()

    def spin(ex: Any) -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.02)

    ex = MultiThreadedExecutor(num_threads=3, context=rig.node.context)
    ex.add_node(rig.node)
    ex.add_node(rig.peer)
    spinner = threading.Thread(target=spin, args=(ex,))
    rig.ex.remove_node(rig.node)
    rig.ex.remove_node(rig.peer)
    spinner.start()
    t0 = time.monotonic()
    try:
        for cam, msg in messages:
            rig.pubs[cam].publish(msg)
        t_pub = time.monotonic() - t0
        # Wait until the node has nothing left: every image it received came out and no
        # new output for 1 s (a loaded machine may pause either side longer), with a
        # deadline.
        deadline, last, last_change = time.monotonic() + 15.0, -1, time.monotonic()
        while time.monotonic() < deadline:
            got = sum(len(v) for v in rig.received.values())
            taken = sum(c['received'] for c in rig.node.counts.values())
            if got != last:
                last, last_change = got, time.monotonic()
            if got == len(messages) or (got == taken and time.monotonic() - last_change > 1.0):
                break
            stop.wait(0.01)
    finally:
        stop.set()
        spinner.join()
        ex.shutdown()
    # The node spins no more (it takes no more images): receive the observations of every
    # image it took (a loaded machine may have left the last ones on the way).
    free_in = sum(c['received'] for c in rig.node.counts.values())
    drain = SingleThreadedExecutor(context=rig.node.context)
    drain.add_node(rig.peer)
    spin_until(drain, lambda: sum(len(v) for v in rig.received.values()) >= free_in, 120.0)
    drain.remove_node(rig.peer)
    drain.shutdown()
    free_out = sum(len(v) for v in rig.received.values())
    print(
        f'\nfree-running: published {len(messages)} images in {t_pub:.2f} s, node received '
        f'{free_in}, observations received {free_out}'
    )
    assert free_out == free_in  # whatever reaches the node is published
    rig.ex.add_node(rig.node)
    rig.ex.add_node(rig.peer)

    # Lock-step: the publisher waits for each observation; nothing may be dropped.
    for c in CAMS:
        rig.received[c].clear()
    base = {c: rig.node.counts[c]['received'] for c in CAMS}
    t0 = time.monotonic()
    for i in range(n_frames):
        for cam in CAMS:
            rig.pubs[cam].publish(image(i, cam, 10**10))
            assert spin_until(rig.ex, lambda c=cam, n=i + 1: len(rig.received[c]) == n, 5.0), (
                f'{cam} frame {i}: no observation'
            )
    dt = time.monotonic() - t0
    for c in CAMS:
        got = rig.received[c]
        assert [m.frame_index for m in got] == list(range(base[c], base[c] + n_frames))
        for i, m in enumerate(got):
            truth = frames[i % len(frames)][0]
            assert np.abs(_sorted(_uv(m)) - _sorted(truth)).max() < 0.1
    print(
        f'lock-step: {2 * n_frames} images in {dt:.2f} s ({2 * n_frames / dt:.0f} images/s), '
        'none dropped'
    )


def test_params_file_is_the_default_config(ros_context: Any) -> None:
    from dataclasses import fields
    from pathlib import Path

    from mocap_calib.core.detection.config import DetectorConfig

    path = Path(__file__).resolve().parents[2] / 'config' / 'detector.yaml'
    node = DetectorNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(path)])
    try:
        declared = set(node.list_parameters([], 0).names)
        in_file = set(rclpy.parameter.parameter_dict_from_yaml_file(str(path), True))
        assert in_file <= declared  # a typo would be ignored silently by rclpy
        expected = {f.name for f in fields(DetectorConfig)} | {'cameras', 'reflection_mask_frames'}
        assert expected <= in_file  # every parameter documented (image_topics: a comment)
        assert node.config == DetectorConfig()
    finally:
        node.destroy_node()
