"""Detection over a bag's image topics into the CSV contract."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.detection.config import DetectorConfig
from mocap_calib.core.errors import BagError
from mocap_calib.core.observations import Observations
from mocap_calib.io.bag_detect import detect_bag
from mocap_calib.io.bags.session import read_session_bag
from mocap_calib.io.messages import camera_of_topic

BAG = Path(__file__).resolve().parents[2] / 'bags' / 'paper4_images'


@pytest.fixture(scope='module')
def fast() -> Observations:
    """The fast mode over every image topic of the bundled bag, detected once: the tests
    below only read it (each full pass over the bag's images costs seconds)."""
    return detect_bag(BAG, DetectorConfig(mode='fast'))


def test_detections_match_the_recorded_markers(fast: Observations) -> None:
    obs = fast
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


def test_tracked_mode_gives_the_fast_mode_blobs(fast: Observations) -> None:
    """Each topic's blobs followed from frame to frame: the same centroids as full scans
    (cam1's rows of the fast pass over every topic: every camera has an image at every
    stamp, so cam1's frame numbers are those of a pass over its topic alone)."""
    tracked = detect_bag(BAG, DetectorConfig(mode='tracked'), topics=['/mocap/cam1/image_raw'])
    cam1 = fast.cam_idx == fast.camera_names.index('cam1')
    assert tracked.camera_names == ('cam1',)
    assert len(tracked) == int(cam1.sum()) > 0
    np.testing.assert_array_equal(tracked.frame, fast.frame[cam1])
    np.testing.assert_allclose(tracked.uv_px, fast.uv_px[cam1], atol=0.05)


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


def _camera_info_bag(
    path: Path,
    images: list[tuple[str, int, np.ndarray]],
    info: tuple[int, int, int, tuple[int, int, int, int]],
) -> None:
    """Images, each followed by its driver's CameraInfo (``info``: sensor width, height,
    binning, roi x, y, w, h) on the ``camera_info`` beside it, as a driver publishes them."""
    from mocap_calib.io.bags.writer import BagWriter

    width, height, binning, (x0, y0, rw, rh) = info
    with BagWriter(path) as bag:
        t = bag.typestore.types
        Header, Time = t['std_msgs/msg/Header'], t['builtin_interfaces/msg/Time']
        for topic in sorted({tp for tp, _, _ in images}):
            bag.add_topic(topic, 'sensor_msgs/msg/Image')
            bag.add_topic(topic.replace('image_raw', 'camera_info'), 'sensor_msgs/msg/CameraInfo')
        for log_ns, (topic, stamp, img) in enumerate(images):
            header = Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id='c')
            h, w = img.shape
            bag.write_message(topic, 2 * log_ns, t['sensor_msgs/msg/Image'](
                header=header, height=h, width=w, encoding='mono8', is_bigendian=0, step=w,
                data=img.reshape(-1)))  # fmt: skip
            cam_info = t['sensor_msgs/msg/CameraInfo'](
                header=header, height=height, width=width, distortion_model='',
                d=np.zeros(0), k=np.zeros(9), r=np.zeros(9), p=np.zeros(12),
                binning_x=binning, binning_y=binning,
                roi=t['sensor_msgs/msg/RegionOfInterest'](
                    x_offset=x0, y_offset=y0, height=rh, width=rw, do_rectify=False),
            )  # fmt: skip
            bag.write_message(topic.replace('image_raw', 'camera_info'), 2 * log_ns + 1, cam_info)


def test_camera_info_binning_and_roi_give_sensor_pixels(tmp_path: Path) -> None:
    """A driver's camera_info beside the images: centroids in sensor pixels (image pixel
    (u, v) -> (2 u + 40, 2 v + 20) for binning 2 and a region at (40, 20)), the sensor's
    size for the calibration; offline detection, a session bag's images and the sizes."""
    from scipy import ndimage

    from mocap_calib.core.errors import ObservationError
    from mocap_calib.io.bags.sizes import recording_image_sizes
    from mocap_calib.lab.render import render_frame

    rng = np.random.default_rng(1)
    spot = np.array([[30.25, 20.5]])  # image px in the 100x80 binned region
    img = render_frame(spot, 3.0, width=100, height=80, rng=rng, noise_sigma=1.0)
    frames = [('/mocap/cam0/image_raw', 10**9 + k * 10**6, img) for k in range(3)]
    _camera_info_bag(tmp_path / 'b', frames, (320, 240, 2, (40, 20, 200, 160)))
    sensor = np.array([[2 * 30.25 + 40, 2 * 20.5 + 20]])
    obs = detect_bag(tmp_path / 'b', DetectorConfig())
    assert obs.frame.tolist() == [0, 1, 2]
    np.testing.assert_allclose(obs.uv_px, np.repeat(sensor, 3, axis=0), atol=0.1)
    assert recording_image_sizes(tmp_path / 'b') == {'cam0': (320, 240)}

    def detector(image: np.ndarray, camera: str) -> np.ndarray:
        labels, n = ndimage.label(image > 100)
        centres = ndimage.center_of_mass(image.astype(float) - 10.0, labels, range(1, n + 1))
        return np.array([(c, r) for r, c in centres]).reshape(-1, 2)

    takes = read_session_bag(tmp_path / 'b', source='images', detector=detector)
    np.testing.assert_allclose(takes['recording'].uv_px, np.repeat(sensor, 3, axis=0), atol=0.1)

    # An image of another size than its camera_info announces is refused, by name.
    _camera_info_bag(tmp_path / 'w', frames, (320, 240, 1, (0, 0, 0, 0)))
    with pytest.raises(
        ObservationError,
        match=r'w: /mocap/cam0/image_raw at stamp 1000000000 ns: image 100x80 px, its '
        r'camera_info announces 320x240 \(sensor 320x240, binning 1x1',
    ):
        detect_bag(tmp_path / 'w', DetectorConfig())
    with pytest.raises(BagError, match=r"topic '/mocap/cam0/image_raw' at stamp 1000000000 ns: "
                                       'image 100x80 px'):  # fmt: skip
        read_session_bag(tmp_path / 'w', source='images', detector=detector)
    # A region outside its sensor is named.
    _camera_info_bag(tmp_path / 'r', frames, (320, 240, 2, (200, 20, 200, 160)))
    with pytest.raises(ObservationError, match=r'/mocap/cam0/camera_info at stamp .* reaches '
                                               'outside its 320x240 sensor'):  # fmt: skip
        detect_bag(tmp_path / 'r', DetectorConfig())


def test_the_bundled_image_bag_has_the_drivers_camera_info() -> None:
    from mocap_calib.io.bags.reader import bag_info

    topics = {t.name: (t.msgtype, t.message_count) for t in bag_info(BAG).topics}
    for c in ('cam0', 'cam1', 'cam2', 'cam3'):
        n_images = topics[f'/mocap/{c}/image_raw'][1]
        assert topics[f'/mocap/{c}/camera_info'] == ('sensor_msgs/msg/CameraInfo', n_images)


def test_the_sample_script_imports() -> None:
    """bags/make_samples.py, which makes the bundled bags, still finds what it uses."""
    from mocap_calib.lab.scripts import load_script

    module = load_script(BAG.parent / 'make_samples.py')
    assert set(module.SAMPLES) == {'paper4_session', 'paper4_images'}
