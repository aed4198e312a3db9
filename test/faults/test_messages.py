"""Bad messages and service requests: refused or counted, logged once per cause, node runs on.

The calibrator node runs in-process (a private context) and its callbacks are called
directly with the messages, as the executor would: what matters here is the answer to
each message, not DDS.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('mocap_calib_msgs.msg')

from mocap_calib_msgs.srv import StartCalibration  # noqa: E402

from mocap_calib.core.errors import ObservationError  # noqa: E402
from mocap_calib.core.matching.sync import StreamSynchronizer, SyncConfig  # noqa: E402
from mocap_calib.io import messages  # noqa: E402
from mocap_calib.lab.simulate import SimSession, truth_wand_samples  # noqa: E402

CAMS = ['cam0', 'cam1', 'cam2', 'cam3']


def _markers(cam: str = 'cam0', frame: int = 0, u: Any = (10.0,), v: Any = (20.0,), **kw: Any):
    m = msgs.MarkerObservations()
    m.camera_name = cam
    m.frame_index = frame
    m.u_px = [float(x) for x in u]
    m.v_px = [float(x) for x in v]
    m.image_width = kw.pop('width', 1280)
    m.image_height = kw.pop('height', 1024)
    sec, nsec = messages.ns_to_stamp_fields(kw.pop('stamp_ns', frame * 8_333_333))
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
    return m


# ------------------------------------------------------------ conversions (pure)

MARKER_CASES = [
    ('uv-lengths', dict(u=(1.0, 2.0), v=(1.0,)), r'camera .cam0. frame 0: 2 u_px but 1 v_px'),
    ('nan', dict(u=(float('nan'),)), r'frame 0: non-finite centroid'),
    ('inf', dict(v=(float('inf'),)), r'frame 0: non-finite centroid'),
    ('negative', dict(u=(-4.0,)), r'centroid outside the 1280x1024 image'),
    ('beyond-image', dict(u=(1280.0,)), r'centroid outside the 1280x1024 image'),
    ('no-camera', dict(cam=''), r'markers: message without camera_name'),
]


@pytest.mark.parametrize(
    'kw, match', [c[1:] for c in MARKER_CASES], ids=[c[0] for c in MARKER_CASES]
)
def test_bad_marker_message(kw: dict[str, Any], match: str) -> None:
    with pytest.raises(ObservationError, match=match):
        messages.observation_from_msg(_markers(**kw), topic='/mocap/cam0/markers')


def test_empty_marker_arrays_are_a_camera_that_sees_nothing() -> None:
    obs = messages.observation_from_msg(_markers(u=(), v=()))
    assert obs.uv_px.shape == (0, 2)


@pytest.fixture
def good_matched(sim: SimSession, matched_msg: Any) -> Any:
    """``good_matched()``: a valid MatchedFrame of the simulated wand (a new one per call)."""
    w = truth_wand_samples(sim.wand)
    i = int(np.flatnonzero(w.valid)[0])
    return lambda: matched_msg(i, w.uv_px[i], w.mask[i], sim.wand.points_w_mm[i])


def _break(kind: str, m: Any) -> Any:
    mk = m.markers[0]
    if kind == 'one-marker':
        m.markers = m.markers[:1]
    elif kind == 'lengths':
        mk.u_px = list(mk.u_px)[:-1]
    elif kind == 'index':
        mk.camera_indices = [9] + list(mk.camera_indices)[1:]
    elif kind == 'unknown-camera':
        m.camera_names = ['cam0', 'cam1', 'camX', 'cam3']
        mk.camera_indices = [2] + list(mk.camera_indices)[1:]
    elif kind == 'twice':
        mk.camera_indices = [mk.camera_indices[0]] * len(mk.camera_indices)
    elif kind == 'nan':
        mk.u_px = [float('nan')] + list(mk.u_px)[1:]
    return m


MATCHED_CASES = [
    ('one-marker', r'frame \d+: 1 valid markers, a wand has 2'),
    ('lengths', r'frame \d+ track 0: \d camera_indices, \d u_px'),
    ('index', r'track 0: camera index 9 outside the 4 cameras'),
    ('unknown-camera', r"track 0: camera 'camX' is not in the rig"),
    ('twice', r"track 0: camera 'cam\d' appears twice"),
    ('nan', r"track 0: camera 'cam\d': non-finite centroid"),
]


@pytest.mark.parametrize('kind, match', MATCHED_CASES, ids=[c[0] for c in MATCHED_CASES])
def test_bad_matched_frame(good_matched: Any, kind: str, match: str) -> None:
    with pytest.raises(ObservationError, match=match):
        messages.wand_sample_from_matched(_break(kind, good_matched()), CAMS)


def test_bad_image_messages() -> None:
    from sensor_msgs.msg import Image

    img = Image(width=4, height=2, encoding='yuv422', step=8, data=bytes(16))
    with pytest.raises(ObservationError, match=r"'yuv422'"):
        messages.image_from_msg(img)
    img = Image(width=4, height=2, encoding='mono8', step=4, data=bytes(5))
    with pytest.raises(ObservationError, match=r'mono8'):
        messages.image_from_msg(img)


# ---------------------------------------------------------------- calibrator node


class _Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def _add(self, level: str, text: str) -> None:
        self.lines.append((level, text))

    def info(self, text: str) -> None:
        self._add('info', text)

    def warning(self, text: str) -> None:
        self._add('warning', text)

    def error(self, text: str) -> None:
        self._add('error', text)


@pytest.fixture
def node(ros_context: Any, tmp_path: Path, small_calibrator: Any):  # type: ignore[no-untyped-def]
    n = small_calibrator(ros_context, tmp_path)
    log = _Log()
    n.get_logger = lambda: log  # type: ignore[method-assign]
    yield n, log
    n.destroy_node()


def test_bad_messages_are_dropped_logged_once_and_the_node_runs_on(
    node: Any, sim: Any, good_matched: Any, static_marker_msgs: Any
) -> None:
    n, log = node
    assert n._on_calibrate(StartCalibration.Request(mode='full'), StartCalibration.Response())
    bad = {
        'uv-lengths': lambda: _markers(u=(1.0, 2.0), v=(1.0,)),
        'nan': lambda: _markers(u=(float('nan'),)),
        'unknown-camera': lambda: _markers(cam='cam7'),
        'outside-configured-image': lambda: _markers(u=(3000.0,), width=0, height=0),
    }
    for _ in range(5):  # five of each cause
        for make in bad.values():
            n._on_markers(make())
    warned = [t for lvl, t in log.lines if lvl == 'warning']
    assert len(warned) == len(bad), warned  # once per cause
    assert any('2 u_px but 1 v_px' in t for t in warned)
    assert any("camera 'cam7': not in the cameras parameter" in t for t in warned)
    assert any("camera 'cam0' static frame 0: centroid (3000, 20) outside its 1280x1024" in t
               for t in warned)  # fmt: skip
    assert n.session.snapshot().static_marker_counts == (0, 0, 0, 0)
    # A frame delivered twice counts once (logged once); the capture then completes.
    good = static_marker_msgs(sim)
    n._on_markers(good[0])
    n._on_markers(good[0])
    for m in good[1:]:
        n._on_markers(m)
    assert n.session.snapshot().static_marker_counts == (10, 10, 10, 10)
    assert sum('again, dropped' in t for _, t in log.lines) == 1
    n._on_work()
    assert n.session.state.name == 'COLLECTING_WAND', n.session.message
    # Bad matched frames of every kind: dropped, one warning per kind of error.
    for _ in range(3):
        for kind, _match in MATCHED_CASES:
            n._on_matched(_break(kind, good_matched()))
    assert n.session.snapshot().wand_frames == 0
    assert sum('dropped matched frame' in t for _, t in log.lines) == len(MATCHED_CASES)
    n._on_matched(good_matched())
    assert n.session.snapshot().wand_frames == 1


def test_stamps_in_the_future_or_backwards_do_not_matter_to_the_calibrator(
    node: Any, sim: Any, static_marker_msgs: Any
) -> None:
    n, _ = node
    assert n._on_calibrate(StartCalibration.Request(mode='full'), StartCalibration.Response())
    good = static_marker_msgs(sim)
    stamps = [2**62, 5, 0, 10**18]  # the far future, backwards, zero
    for i, m in enumerate(good):
        sec, nsec = messages.ns_to_stamp_fields(stamps[i % len(stamps)])
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        n._on_markers(m)
    assert n.session.snapshot().static_marker_counts == (10, 10, 10, 10)


SERVICE_CASES = [
    ('unknown-mode', dict(mode='sideways'), r"mode: unknown 'sideways'; choose one of"),
    ('negative-wand', dict(wand_length_mm=-250.0), r'wand_length_mm must be in \(0, 10000\]'),
    ('nan-wand', dict(wand_length_mm=float('nan')), r'wand_length_mm must be in .* got nan'),
    ('inf-wand', dict(wand_length_mm=float('inf')), r'wand_length_mm must be in .* got inf'),
    ('absurd-wand', dict(wand_length_mm=25_000.0), r'wand_length_mm must be in .* got 25000'),
    ('unknown-method', dict(method='magic'), r"method: unknown 'magic'; choose one of"),
    ('few-frames', dict(target_wand_frames=5), r'target_wand_frames must be in \[20, 1000000\]'),
    ('refine-nothing', dict(mode='refine'), r'refine needs a current calibration'),
]


@pytest.mark.parametrize('kw, match', [c[1:] for c in SERVICE_CASES],
                         ids=[c[0] for c in SERVICE_CASES])  # fmt: skip
def test_bad_service_request(node: Any, kw: dict[str, Any], match: str) -> None:
    import re

    n, _ = node
    response = n._on_calibrate(StartCalibration.Request(**kw), StartCalibration.Response())
    assert not response.success and re.search(match, response.message), response.message
    assert response.message.endswith('(state idle)')
    assert n.session.state.name == 'IDLE'
    assert not (n.log_path.exists())  # nothing started, no session file
    ok = n._on_calibrate(StartCalibration.Request(mode='full'), StartCalibration.Response())
    assert ok.success


# --------------------------------------------------------- matcher's synchroniser


def _sync() -> StreamSynchronizer[int]:
    return StreamSynchronizer(
        SyncConfig(camera_names=('a', 'b'), tolerance_ns=1000, timeout_ns=10**6, max_pending=8)
    )


def test_stamps_going_backwards_are_counted() -> None:
    s = _sync()
    for k in range(3):
        s.push('a', k * 10**7, k, k, 0)
        s.push('b', k * 10**7, k, k, 0)
    assert s.push('a', 5, 9, 9, 0) == []  # backwards: late, counted, not raised
    assert s.counters.out_of_order == 1 and s.counters.late == 1 and s.counters.complete == 3


def test_one_stamp_in_the_future_does_not_stop_the_matcher() -> None:
    s = _sync()
    s.push('a', 0, 0, 0, 0)
    s.push('b', 0, 0, 0, 0)
    s.push('a', 10**18, 1, 1, 0)  # a clock glitch of one camera
    s.poll(2 * 10**6)  # released by the timeout
    out = []
    for k in range(1, 5):
        out += s.push('a', k * 10**7, k, k, 3 * 10**6)
        out += s.push('b', k * 10**7, k, k, 3 * 10**6)
    assert len([g for g in out if g.complete]) == 4, s.counters
