"""Detection over a bag's image topics into the CSV contract."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.detection.config import DetectorConfig
from mocap_calib.core.errors import BagError
from mocap_calib.io.bag_detect import detect_bag
from mocap_calib.io.bags.session import read_session_bag
from mocap_calib.io.messages import camera_of_topic

BAG = Path(__file__).resolve().parents[2] / 'bags' / 'paper4_images'


def test_detections_match_the_recorded_markers() -> None:
    obs = detect_bag(BAG, DetectorConfig(mode='fast'))
    assert obs.camera_names == ('cam0', 'cam1', 'cam2', 'cam3')
    recorded = read_session_bag(BAG, source='markers')
    n_frames = sum(int(np.unique(o.frame).size) for o in recorded.values())
    assert int(np.unique(obs.frame).size) == n_frames  # one frame number per stamp
    # Every recorded (simulated) centroid of the first frames has a detection nearby.
    first = recorded['static']
    for c in range(4):
        det = obs.uv_px[(obs.frame == 0) & (obs.cam_idx == c)]
        ref = first.uv_px[(first.frame == 0) & (first.cam_idx == c)]
        d = np.linalg.norm(ref[:, None] - det[None], axis=2).min(axis=1)
        assert np.all(d < 0.5), d


def test_camera_names_and_errors(tmp_path: Path) -> None:
    assert camera_of_topic('/cam0/image_raw') == 'cam0'
    assert camera_of_topic('/mocap/cam3/image_raw') == 'cam3'
    with pytest.raises(BagError, match='no namespace'):
        camera_of_topic('/image_raw')
    with pytest.raises(BagError, match="topic '/mocap/cam0/markers' is not an image topic"):
        detect_bag(BAG, DetectorConfig(), topics=['/mocap/cam0/markers'])
    junk = tmp_path / 'x.mcap'
    junk.write_bytes(b'not a bag')
    with pytest.raises(BagError, match='x.mcap'):
        detect_bag(junk, DetectorConfig())


def _image_bag(path: Path, images: list[tuple[str, int, np.ndarray]]) -> None:
    """A bag of mono8 ``sensor_msgs/Image`` messages: (topic, header stamp ns, image)."""
    from mocap_calib.io.bags.writer import BagWriter

    with BagWriter(path) as bag:
        store = bag.typestore
        image_t = store.types['sensor_msgs/msg/Image']
        header_t = store.types['std_msgs/msg/Header']
        time_t = store.types['builtin_interfaces/msg/Time']
        for topic in sorted({t for t, _, _ in images}):
            bag.add_topic(topic, 'sensor_msgs/msg/Image')
        for log_ns, (topic, stamp, img) in enumerate(images):
            h, w = img.shape
            stamp_t = time_t(sec=stamp // 10**9, nanosec=stamp % 10**9)
            msg = image_t(
                header=header_t(stamp=stamp_t, frame_id=topic),
                height=h,
                width=w,
                encoding='mono8',
                is_bigendian=0,
                step=w,
                data=img.reshape(-1),
            )
            bag.write_message(topic, log_ns, msg)


def test_frames_numbered_by_stamp_including_empty_frames(tmp_path: Path) -> None:
    """Every image stamp is a frame, blobs or not; numbers follow the stamps, not the log."""
    from mocap_calib.io.csvfiles import read_observations, write_observations
    from mocap_calib.lab.render import render_frame

    rng = np.random.default_rng(0)
    spots = {'cam0': (50.3, 40.7), 'cam1': (101.6, 70.2)}

    def frame(cam: str, lit: bool) -> np.ndarray:
        uv = np.array([spots[cam]]) if lit else np.zeros((0, 2))
        return render_frame(uv, 4.0, width=160, height=120, rng=rng, noise_sigma=2.0)

    t0 = 5 * 10**9
    topics = {'cam0': '/cam0/image_raw', 'cam1': '/rig/cam1/image_raw'}
    # Stamps t0, t0+1 ms (nothing in view), t0+2 ms; logged out of stamp order.
    plan = [
        ('cam1', 2, True),
        ('cam0', 0, True),
        ('cam0', 1, False),
        ('cam1', 1, False),
        ('cam1', 0, True),
        ('cam0', 2, True),
    ]
    _image_bag(tmp_path / 'b', [(topics[c], t0 + k * 10**6, frame(c, lit)) for c, k, lit in plan])
    obs = detect_bag(tmp_path / 'b', DetectorConfig())
    assert obs.camera_names == ('cam0', 'cam1')
    pairs = sorted(zip(obs.frame.tolist(), obs.cam_idx.tolist(), strict=True))
    assert pairs == [(0, 0), (0, 1), (2, 0), (2, 1)]
    for c, cam in enumerate(obs.camera_names):
        assert np.abs(obs.uv_px[obs.cam_idx == c] - spots[cam]).max() < 0.05
    only = detect_bag(tmp_path / 'b', DetectorConfig(), topics=['/rig/cam1/image_raw'])
    assert only.camera_names == ('cam1',) and only.frame.tolist() == [0, 2]
    write_observations(tmp_path / 'o.csv', obs)  # the CSV contract round trip
    back = read_observations(tmp_path / 'o.csv')
    assert back.frame.tolist() == obs.frame.tolist()


def test_two_topics_of_one_camera_are_refused(tmp_path: Path) -> None:
    img = np.full((120, 160), 20, dtype=np.uint8)
    _image_bag(tmp_path / 'b', [('/a/cam0/image_raw', 0, img), ('/b/cam0/image_raw', 0, img)])
    with pytest.raises(
        BagError,
        match="'/a/cam0/image_raw' and '/b/cam0/image_raw' both give "
        "camera 'cam0'; choose one with --topics",
    ):
        detect_bag(tmp_path / 'b', DetectorConfig())
    one = detect_bag(tmp_path / 'b', DetectorConfig(), topics=['/b/cam0/image_raw'])
    assert one.camera_names == ('cam0',)
