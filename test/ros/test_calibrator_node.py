"""Calibrator node in-process: a whole calibration from simulated observations."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('mocap_calib_msgs.msg')

from mocap_calib_msgs.srv import CancelCalibration, StartCalibration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402

from mocap_calib.io import messages  # noqa: E402
from mocap_calib.io.session_log import read_session_log  # noqa: E402
from mocap_calib.io.yamlfiles import load_yaml  # noqa: E402
from mocap_calib.lab.simulate import SimConfig, simulate_session, truth_wand_samples  # noqa: E402
from mocap_calib.ros import conversions as conv  # noqa: E402
from mocap_calib.ros.calibrator_node import CalibratorNode  # noqa: E402

LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
CAMS = ['cam0', 'cam1', 'cam2', 'cam3']


@pytest.fixture(autouse=True)
def _reports_where_read(request: pytest.FixtureRequest, undrawn_reports: Any) -> None:
    """A published calibration's report is seconds of plotting (five matplotlib figures,
    more than the calibration itself): the node draws it only in the tests that read it,
    those asking for ``drawn_report`` (conftest's ``undrawn_reports`` elsewhere)."""
    if 'drawn_report' not in request.fixturenames:
        undrawn_reports()


@pytest.fixture
def drawn_report() -> None:
    """The node draws the report of what it publishes (see ``_reports_where_read``)."""


@pytest.fixture
def setup(ros_context: Any, tmp_path: Path, small_calibrator: Any):  # type: ignore[no-untyped-def]
    node = small_calibrator(ros_context, tmp_path)
    peer = rclpy.create_node('peer', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer)
    yield node, peer, ex, tmp_path
    ex.shutdown()
    node.destroy_node()
    peer.destroy_node()


@pytest.fixture(scope='module')
def sim() -> Any:
    """The session most tests feed (12 static frames, 400 wand frames, seed 4), simulated
    once: the tests only read it."""
    return simulate_session(
        SimConfig(wand_frames=400, validation_frames=5, static_frames=12), np.random.default_rng(4)
    )


@pytest.fixture
def stalling(ros_context: Any, tmp_path: Path, small_calibrator: Any):  # type: ignore[no-untyped-def]
    """A calibrator with stall_s 5 s writing into ``tmp_path``, started (mode full), and
    the status messages it publishes, in a list."""
    node = small_calibrator(ros_context, tmp_path, {'stall_s': 5.0})
    shown: list[Any] = []
    node.status_pub.publish = shown.append  # type: ignore[method-assign]
    assert node._on_calibrate(StartCalibration.Request(mode='full'),
                              StartCalibration.Response()).success  # fmt: skip
    yield node, shown
    node.destroy_node()


def _call(ex: Any, spin_until: Any, client: Any, request: Any) -> Any:
    assert spin_until(ex, client.service_is_ready, 10.0)
    future = client.call_async(request)
    assert spin_until(ex, future.done, 10.0)
    return future.result()


def test_full_calibration_busy_and_cancel(setup, spin_until, matched_msg, sim) -> None:  # type: ignore[no-untyped-def]
    node, peer, ex, out = setup
    s = sim
    start = peer.create_client(StartCalibration, '/calibrator/calibrate')
    cancel = peer.create_client(CancelCalibration, '/calibrator/cancel')
    infos: dict[str, Any] = {}
    statuses: list[Any] = []
    rigs: list[Any] = []
    for c in CAMS:
        peer.create_subscription(
            CameraInfo,
            f'/mocap/calibration/{c}/camera_info',
            lambda m, c=c: infos.__setitem__(c, m),
            LATCHED,
        )
    peer.create_subscription(
        msgs.CalibrationStatus, '/mocap/calibration/status', statuses.append, 10
    )
    peer.create_subscription(msgs.RigCalibration, '/mocap/rig', rigs.append, LATCHED)
    marker_pubs = {
        c: peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', 100) for c in CAMS
    }
    matched_pub = peer.create_publisher(msgs.MatchedFrame, '/mocap/matched', 100)

    # Cancel with nothing running is refused; start, a second start is refused as busy.
    assert not _call(ex, spin_until, cancel, CancelCalibration.Request()).success
    req = StartCalibration.Request(mode='full')
    assert _call(ex, spin_until, start, req).success
    busy = _call(ex, spin_until, start, req)
    assert not busy.success and 'busy' in busy.message and 'capturing_static' in busy.message
    assert _call(ex, spin_until, cancel, CancelCalibration.Request()).success
    bad = _call(ex, spin_until, start, StartCalibration.Request(mode='sideways'))
    assert not bad.success and "unknown 'sideways'" in bad.message
    assert _call(ex, spin_until, start, req).success

    assert spin_until(
        ex, lambda: all(p.get_subscription_count() for p in marker_pubs.values()), 10.0
    )
    obs = s.static.observations
    for f in range(12):
        for ci, c in enumerate(CAMS):
            rows = (obs.frame == f) & (obs.cam_idx == ci)
            fo = messages.FrameObservation(
                c, f, f * 8_333_333, obs.uv_px[rows], np.full(int(rows.sum()), np.nan), 1280, 1024
            )
            marker_pubs[c].publish(conv.markers_msg(fo))
    assert spin_until(ex, lambda: any(st.state_name == 'collecting_wand' for st in statuses), 20.0)
    assert spin_until(ex, lambda: bool(rigs) and not rigs[-1].gates_passed, 5.0)

    wand = truth_wand_samples(s.wand)
    assert spin_until(ex, lambda: matched_pub.get_subscription_count() > 0, 10.0)
    sent = 0
    for i in np.flatnonzero(wand.valid)[:330]:
        matched_pub.publish(
            matched_msg(int(i), wand.uv_px[i], wand.mask[i], s.wand.points_w_mm[i])
        )
        sent += 1
        if sent % 25 == 0 and sent < 300:  # lock-step: the publisher waits for the node
            assert spin_until(ex, lambda n=sent: node.session.snapshot().wand_frames >= n, 10.0)
    assert spin_until(ex, lambda: len(infos) == 4, 60.0), (
        statuses[-1].message if statuses else 'no status'
    )
    assert spin_until(ex, lambda: statuses[-1].state_name == 'published', 10.0)
    assert any(st.state_name == 'collecting_wand' for st in statuses)
    assert statuses[-1].progress == pytest.approx(1.0) and statuses[-1].wand_frames >= 300
    # While collecting, the live wand-length error is the matched frames' own (their true
    # points: 0 to rounding; NaN before the first frame): how many statuses fall in the
    # collection depends on scheduling, what they show does not. Once refined, it is the
    # refined rig's on the collected frames (noisy centroids: clearly above rounding).
    during = [st.live_wand_length_error_mm for st in statuses
              if st.state_name == 'collecting_wand']  # fmt: skip
    assert during and all(np.isnan(e) or e < 1e-9 for e in during), during
    refined = node.session.refined.after.wand_length_mm.mean
    assert 1e-6 < refined < 1.0
    assert statuses[-1].live_wand_length_error_mm == pytest.approx(refined, rel=1e-12)
    # CameraInfo round-trips to the camera_info YAML written beside calibration.yaml.
    for c in CAMS:
        data = load_yaml(out / f'{c}.yaml')
        assert np.allclose(infos[c].k, data['camera_matrix']['data'], rtol=0, atol=1e-9)
        assert np.allclose(infos[c].d, data['distortion_coefficients']['data'], rtol=0, atol=1e-12)
        true = s.rig.cameras[CAMS.index(c)]
        assert abs(infos[c].k[0] - true.K[0, 0]) < 0.02 * true.K[0, 0]
    assert rigs[-1].gates_passed and len(rigs[-1].cameras) == 4
    assert (out / 'calibration.yaml').exists()
    # The camera driver's topic beside image_raw is left to the driver (REP 105 frame).
    assert all(peer.count_publishers(f'/mocap/{c}/camera_info') == 0 for c in CAMS)
    assert infos['cam2'].header.frame_id == 'cam2_optical_frame'


def test_camera_info_topic_is_a_parameter(
    ros_context: Any, tmp_path: Path, small_calibrator: Any
) -> None:
    """Markers-only cameras (no driver camera_info) may take the driver's topic; a
    template without '{camera}' is refused by name."""
    from mocap_calib.core.errors import ConfigError

    node = small_calibrator(ros_context, tmp_path, {'camera_info_topic': '/rig/{camera}/info'})
    try:
        assert sorted(p.topic_name for p in node.info_pubs.values()) == [
            f'/rig/{c}/info' for c in CAMS
        ]
    finally:
        node.destroy_node()
    with pytest.raises(
        ConfigError, match=r"camera_info_topic '/rig/info' must contain '\{camera\}'"
    ):
        small_calibrator(ros_context, tmp_path / 'b', {'camera_info_topic': '/rig/info'})


def _feed(
    node: CalibratorNode,
    s: Any,
    make: Any,
    *,
    static: bool,
    wand: range,
    stamped: bool = False,
    first_index: int | None = None,
) -> None:
    """Drive the session directly through the node's callbacks (the message path).

    ``stamped``: wand frame i is stamped 100 s + i * 8333333 ns (a recording's stamps)
    and its cameras' raw blobs go before it, with the same stamp; ``first_index``: the
    matched frames are numbered from this one on, as a restarted matcher numbers them
    (default: their simulation index)."""
    obs = s.static.observations
    if static:
        for f in range(10):
            for ci, c in enumerate(CAMS):
                rows = (obs.frame == f) & (obs.cam_idx == ci)
                fo = messages.FrameObservation(
                    c, f, f, obs.uv_px[rows], np.full(int(rows.sum()), np.nan), 1280, 1024
                )
                node._on_markers(conv.markers_msg(fo))
        node._on_work()
    w = truth_wand_samples(s.wand)
    valid = np.flatnonzero(w.valid)
    wobs = s.wand.observations
    for j, i in enumerate(valid[wand.start : wand.stop]):
        index = int(i) if first_index is None else first_index + j
        msg = make(index, w.uv_px[i], w.mask[i], s.wand.points_w_mm[i])
        if stamped:
            stamp = 100_000_000_000 + int(i) * 8_333_333
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            for ci, c in enumerate(CAMS):
                rows = (wobs.frame == i) & (wobs.cam_idx == ci)
                fo = messages.FrameObservation(
                    c, int(i), stamp, wobs.uv_px[rows], np.full(int(rows.sum()), np.nan),
                    1280, 1024,
                )  # fmt: skip
                node._on_markers(conv.markers_msg(fo))
        node._on_matched(msg)


def _assert_report(out: Path, method: str, *, plots: int) -> None:
    """errors.json and a self-contained report.html with ``plots`` non-empty PNGs in out;
    ``mocap-calib report`` can draw the page again from the directory alone."""
    from mocap_calib.io.report import write_report

    summary = json.loads((out / 'errors.json').read_text())
    assert summary['method'] == method
    assert ('gates' in summary) == (method != 'dlt')
    page = (out / 'report.html').read_text()
    pngs = sorted((out / 'report_files').glob('*.png'))
    assert len(pngs) == plots and all(p.stat().st_size > 1000 for p in pngs)
    assert page.count('src="data:image/png;base64,') == plots
    assert (out / 'report_data.npz').stat().st_size > 0
    assert write_report(out).read_text().count('data:image/png;base64,') == plots


def test_failed_gates_get_a_candidate_report(
    ros_context: Any, tmp_path: Path, matched_msg: Any, small_calibrator: Any, sim: Any
) -> None:
    s = sim
    node = small_calibrator(ros_context, tmp_path, {'gates.max_reprojection_rms_px': 0.001})
    assert node._on_calibrate(
        StartCalibration.Request(mode='full'), StartCalibration.Response()
    ).success
    _feed(node, s, matched_msg, static=True, wand=range(0, 300))
    node._on_work()
    assert node.session.state.name == 'FAILED'
    assert not (tmp_path / 'report.html').exists()
    _assert_report(tmp_path / 'candidate', 'lm', plots=5)
    assert 'FAILED' in (tmp_path / 'candidate' / 'report.html').read_text()
    node.destroy_node()


def test_resume_after_a_crash_gives_the_same_calibration(
    ros_context: Any, tmp_path: Path, matched_msg: Any, small_calibrator: Any, sim: Any
) -> None:
    s = sim
    req = StartCalibration.Request(mode='full')
    # Uninterrupted run.
    a = small_calibrator(ros_context, tmp_path / 'a')
    assert a._on_calibrate(req, StartCalibration.Response()).success
    _feed(a, s, matched_msg, static=True, wand=range(0, 300))
    a._on_work()
    assert a.session.state.name == 'PUBLISHED', a.session.message
    a.destroy_node()
    # Interrupted after 150 wand frames: the node dies, only its session file survives.
    b = small_calibrator(ros_context, tmp_path / 'b')
    assert b._on_calibrate(req, StartCalibration.Response()).success
    _feed(b, s, matched_msg, static=True, wand=range(0, 150))
    b.destroy_node()  # no close: as after kill -9, only flushed lines count
    log = (tmp_path / 'b' / 'session.log').read_text()
    (tmp_path / 'b' / 'session.log').write_text(log + 'W 999 250.0 1')  # a torn last line
    c = small_calibrator(ros_context, tmp_path / 'b', {'resume': True})
    assert c.session.state.name == 'COLLECTING_WAND' and c.session.snapshot().wand_frames == 150
    _feed(c, s, matched_msg, static=False, wand=range(150, 300))
    c._on_work()
    assert c.session.state.name == 'PUBLISHED', c.session.message
    c.destroy_node()
    ya = load_yaml(tmp_path / 'a' / 'calibration.yaml')['cameras']
    yb = load_yaml(tmp_path / 'b' / 'calibration.yaml')['cameras']
    assert ya == yb  # to the last digit
    assert (tmp_path / 'b' / 'session.done').exists()


def test_a_restarted_replay_after_resume_counts_no_frame_twice(
    ros_context: Any, tmp_path: Path, matched_msg: Any, small_calibrator: Any, sim: Any
) -> None:
    """Issue 16: after kill -9 and resume, a replay started again sends the first frames
    again, numbered from 0 by a restarted matcher (or further on by a running one): they
    are known by their stamps (recorded in the session file) and dropped, their raw blobs
    sent again are paired with them by stamp, and the calibration is the uninterrupted
    one to the last digit."""
    s = sim
    req = StartCalibration.Request(mode='full')
    a = small_calibrator(ros_context, tmp_path / 'a')
    assert a._on_calibrate(req, StartCalibration.Response()).success
    _feed(a, s, matched_msg, static=True, wand=range(0, 300), stamped=True)
    a._on_work()
    assert a.session.state.name == 'PUBLISHED', a.session.message
    a.destroy_node()
    ya = load_yaml(tmp_path / 'a' / 'calibration.yaml')['cameras']
    for name, first_index in (('restarted', 0), ('running', 5000)):
        out = tmp_path / name
        b = small_calibrator(ros_context, out)
        assert b._on_calibrate(req, StartCalibration.Response()).success
        _feed(b, s, matched_msg, static=True, wand=range(0, 150), stamped=True)
        b.destroy_node()  # killed
        wand = read_session_log(out / 'session.log', len(CAMS)).wand
        assert len(wand) == 150 and all(r[4] is not None for r in wand)  # stamps recorded
        c = small_calibrator(ros_context, out, {'resume': True})
        assert c.session.snapshot().wand_frames == 150
        # The replay from its start: the static take again, then every wand frame.
        _feed(c, s, matched_msg, static=True, wand=range(0, 300), stamped=True,
              first_index=first_index)  # fmt: skip
        assert c.session.repeated_wand_frames == 150
        c._on_work()
        assert c.session.state.name == 'PUBLISHED', c.session.message
        c.destroy_node()
        assert load_yaml(out / 'calibration.yaml')['cameras'] == ya, name  # to the last digit


def test_refine_and_static_only_modes(
    ros_context: Any,
    tmp_path: Path,
    matched_msg: Any,
    small_calibrator: Any,
    sim: Any,
    drawn_report: None,
) -> None:
    s = sim
    a = small_calibrator(ros_context, tmp_path)
    refused = a._on_calibrate(StartCalibration.Request(mode='refine'), StartCalibration.Response())
    assert not refused.success and 'needs a current calibration' in refused.message
    assert a._on_calibrate(
        StartCalibration.Request(mode='static-only'), StartCalibration.Response()
    ).success
    _feed(a, s, matched_msg, static=True, wand=range(0))
    assert a.session.state.name == 'PUBLISHED'
    static_rig = load_yaml(tmp_path / 'calibration.yaml')
    assert static_rig['method'] == 'dlt'
    _assert_report(tmp_path, 'dlt', plots=1)  # static only: the layout, no wand plots
    a.destroy_node()
    # A new node starts from the written calibration; refine needs no static frame and
    # keeps the world frame (the stored static samples).
    b = small_calibrator(ros_context, tmp_path)
    assert b.session.current is not None
    assert b._on_calibrate(
        StartCalibration.Request(mode='refine'), StartCalibration.Response()
    ).success
    assert b.session.state.name == 'COLLECTING_WAND'
    _feed(b, s, matched_msg, static=False, wand=range(0, 300))
    b._on_work()
    assert b.session.state.name == 'PUBLISHED', b.session.message
    refined = load_yaml(tmp_path / 'calibration.yaml')
    assert refined['method'] == 'lm'
    _assert_report(tmp_path, 'lm', plots=5)

    def centre_error_mm(cams: list[dict[str, Any]]) -> float:
        return float(
            np.mean(
                [
                    np.linalg.norm(np.array(c['center_mm']) - t.center_w_mm)
                    for c, t in zip(cams, s.rig.cameras, strict=True)
                ]
            )
        )

    # The wand refinement moves the cameras much closer to the truth than the DLT.
    assert centre_error_mm(refined['cameras']) < 0.5 * centre_error_mm(static_rig['cameras'])
    b.destroy_node()


def test_published_calibrations_are_archived(
    ros_context: Any, tmp_path: Path, matched_msg: Any, small_calibrator: Any
) -> None:
    s = simulate_session(
        SimConfig(wand_frames=5, validation_frames=5, static_frames=12), np.random.default_rng(4)
    )
    a = small_calibrator(ros_context, tmp_path)
    assert a._on_calibrate(
        StartCalibration.Request(mode='static-only'), StartCalibration.Response()
    ).success
    _feed(a, s, matched_msg, static=True, wand=range(0))
    assert a.session.state.name == 'PUBLISHED'
    a.destroy_node()
    entries = sorted((tmp_path / 'history').iterdir())
    assert len(entries) == 1 and (entries[0] / 'calibration.yaml').exists()
    # With its inputs: the session file (every observation used) and the provenance.
    from mocap_calib.io.export import history_entry
    from mocap_calib.io.session_log import read_session_log

    kept = read_session_log(entries[0] / 'session.log', 4)
    assert kept.header['mode'] == 'static-only'
    assert len(kept.static) == 4 * a.session.config.static_frames  # every frame it took
    entry = history_entry(entries[0])
    assert 'source=live' in entry.inputs and 'mode=static-only' in entry.inputs
    assert 'session=session.log' in entry.inputs and entry.created


def test_refine_parameters_reach_the_optimiser(
    ros_context: Any, tmp_path: Path, small_calibrator: Any
) -> None:
    default = small_calibrator(ros_context, tmp_path / 'a')
    assert default.session.config.pipeline.refine.polish is True
    node = small_calibrator(ros_context, tmp_path / 'b', {
        'refine.polish': False, 'refine.outlier_factor': 4.0, 'refine.ridge': 0.5,
        'refine.frame_tolerance_mm': 0.05})  # fmt: skip
    refine = node.session.config.pipeline.refine
    assert (refine.polish, refine.outlier_factor, refine.ridge) == (False, 4.0, 0.5)
    assert refine.frame_tolerance_mm == 0.05
    assert default.session.config.pipeline.refine.frame_tolerance_mm == 0.0
    default.destroy_node()
    node.destroy_node()
    from mocap_calib.core.errors import ConfigError

    with pytest.raises(ConfigError, match='refine.outlier_factor must be a number > 1, got 1.0'):
        small_calibrator(ros_context, tmp_path / 'c', {'refine.outlier_factor': 1.0})


def test_the_distortion_prior_is_a_parameter_per_coefficient(
    ros_context: Any, tmp_path: Path, small_calibrator: Any
) -> None:
    """refine.distortion_prior_sd.<k1|k2|p1|p2|k3>: the final step's prior (RefineConfig's
    mapping), sd per coefficient, negative = no prior; default the offline one, {k2: 0.1};
    a change applies from the next calibration, a bad value is refused naming it."""
    from rclpy.parameter import Parameter

    from mocap_calib.core.errors import ConfigError
    from mocap_calib.core.refine.optimize import RefineConfig

    default = small_calibrator(ros_context, tmp_path / 'a')
    prior = default.session.config.pipeline.refine.distortion_prior_sd
    assert prior == RefineConfig().distortion_prior_sd == (('k2', 0.1),)
    assert default.get_parameter('refine.distortion_prior_sd.k1').value == -1.0
    assert default.get_parameter('refine.distortion_prior_sd.k2').value == 0.1
    sd = 'refine.distortion_prior_sd.'
    done = default.set_parameters(
        [Parameter(sd + 'k1', value=0.2), Parameter(sd + 'k2', value=-1.0)]
    )
    assert all(r.successful for r in done)
    assert default.session.config.pipeline.refine.distortion_prior_sd == (('k1', 0.2),)
    refused = default.set_parameters([Parameter('refine.distortion_prior_sd.p1', value=0.0)])
    assert not refused[0].successful
    assert 'refine.distortion_prior_sd.p1 must be a finite number > 0, got 0.0' in (
        refused[0].reason
    )
    assert default.session.config.pipeline.refine.distortion_prior_sd == (('k1', 0.2),)
    default.destroy_node()
    node = small_calibrator(ros_context, tmp_path / 'b', {
        'refine.distortion_prior_sd.k2': -1.0, 'refine.distortion_prior_sd.p2': 0.01})  # fmt: skip
    assert node.session.config.pipeline.refine.distortion_prior_sd == (('p2', 0.01),)
    node.destroy_node()
    none = small_calibrator(ros_context, tmp_path / 'c', {'refine.distortion_prior_sd.k2': -1.0})
    assert none.session.config.pipeline.refine.distortion_prior_sd == ()  # no prior at all
    none.destroy_node()
    with pytest.raises(ConfigError, match=r'refine.distortion_prior_sd.k3 must be a finite '
                       r'number > 0, got nan'):  # fmt: skip
        small_calibrator(ros_context, tmp_path / 'd',
                         {'refine.distortion_prior_sd.k3': math.nan})  # fmt: skip


def test_rematch_parameters_reach_the_pipeline(
    ros_context: Any, tmp_path: Path, small_calibrator: Any
) -> None:
    """rematch.* (core/rematch.py) are node parameters, read-only after start-up."""
    from rclpy.parameter import Parameter

    from mocap_calib.core.errors import ConfigError
    from mocap_calib.core.rematch import RematchConfig

    default = small_calibrator(ros_context, tmp_path / 'a')
    assert default.session.config.pipeline.rematch == RematchConfig()
    default.destroy_node()
    node = small_calibrator(ros_context, tmp_path / 'b', {
        'rematch.max_passes': 5, 'rematch.first_gate_px': 30.0,
        'rematch.first_length_gate': 0.25})  # fmt: skip
    rm = node.session.config.pipeline.rematch
    assert (rm.max_passes, rm.first_gate_px, rm.first_length_gate) == (5, 30.0, 0.25)
    refused = node.set_parameters([Parameter('rematch.max_passes', value=2)])[0]
    assert not refused.successful and node.session.config.pipeline.rematch.max_passes == 5
    node.destroy_node()
    with pytest.raises(ConfigError, match=r'rematch.first_length_gate must be in \(0, 1\)'):
        small_calibrator(ros_context, tmp_path / 'c', {'rematch.first_length_gate': 1.0})


def _take(name: str, first: int, count: int) -> Any:
    from std_msgs.msg import String

    from mocap_calib.io.bags import TakeRecord

    record = TakeRecord(name, first, count, first * 8_333_333, 120.0, tuple(CAMS), 250.0)
    return String(data=record.to_yaml())


def test_the_recorded_end_of_the_wand_take_ends_the_collection(
    ros_context: Any, tmp_path: Path, matched_msg: Any, small_calibrator: Any, sim: Any
) -> None:
    """290 valid wand frames of a 300 target, then the frame the take record calls its
    last (no valid wand in it): the collection ends there and the calibration goes on
    with the 290, instead of waiting for frames that will never come."""
    s = sim
    node = small_calibrator(ros_context, tmp_path, {'gates.min_coverage': 0.03})
    assert node._on_calibrate(StartCalibration.Request(mode='full'),
                              StartCalibration.Response()).success  # fmt: skip
    node._on_take(_take('static', 0, 10))
    _feed(node, s, matched_msg, static=True, wand=range(0, 0))
    node._on_take(_take('wand', 10, 400))
    w = truth_wand_samples(s.wand)
    for i in np.flatnonzero(w.valid)[:290]:
        msg = matched_msg(int(i), w.uv_px[i], w.mask[i], s.wand.points_w_mm[i])
        msg.header.stamp.nanosec = (10 + int(i)) * 8_333_333 % 1_000_000_000
        msg.header.stamp.sec = (10 + int(i)) * 8_333_333 // 1_000_000_000
        node._on_matched(msg)
    assert node.session.state.name == 'COLLECTING_WAND' and not node.session.wand_ready
    last = msgs.MatchedFrame(wand_valid=False)
    last.header.stamp.sec, last.header.stamp.nanosec = divmod(409 * 8_333_333, 1_000_000_000)
    node._on_matched(last)
    assert node.session.wand_ready
    assert 'the recorded wand take ended (frames 10..409' in node.session.message
    assert '290 of 300 wand frames collected' in node.session.message
    node._on_work()
    assert node.session.state.name == 'PUBLISHED', node.session.message
    assert node.session.snapshot().wand_frames == 290
    # the session file says the take ended early, and why
    events = [text for _, text in read_session_log(tmp_path / 'session.done', 4).events]
    assert len(events) == 1
    assert events[0].startswith('wand collection ended early: the recorded wand take ended '
                                '(frames 10..409, last stamp ')  # fmt: skip
    assert events[0].endswith('): 290 of 300 wand frames collected')
    node.destroy_node()


def test_collect_timeout_fails_naming_what_was_short(
    ros_context: Any, tmp_path: Path, matched_msg: Any, small_calibrator: Any, sim: Any
) -> None:
    s = sim
    node = small_calibrator(ros_context, tmp_path, {'collect_timeout_s': 30.0})
    assert node._on_calibrate(StartCalibration.Request(mode='full'),
                              StartCalibration.Response()).success  # fmt: skip
    _feed(node, s, matched_msg, static=True, wand=range(0, 12))
    node._on_work()  # the collection's clock starts
    assert node.session.state.name == 'COLLECTING_WAND'
    node.live.collect_since_s -= 31.0  # as if 31 s had passed
    node._on_work()
    assert node.session.state.name == 'FAILED'
    assert node.session.message.startswith(
        'collect_timeout_s (30 s) passed with 12 of 300 wand frames, too few to optimise: '
        '12 wand frames < 20; camera '
    ), node.session.message
    events = [text for _, text in read_session_log(tmp_path / 'session.log', 4).events]
    assert events == [
        'wand collection ended early: collect_timeout_s (30 s) passed: 12 of 300 wand frames '
        'collected',
        f'calibration failed: {node.session.message}',
    ]
    node.destroy_node()


def test_a_stall_and_its_end_are_in_the_status_the_log_and_the_session_file(
    tmp_path: Path, matched_msg: Any, sim: Any, stalling: Any
) -> None:
    """No wand frame for longer than stall_s: the status says why (here no matcher on
    /mocap/progress at all), the node logs it and the session file keeps it, and its end
    when frames come again. No clock is waited on: the last frame is set back."""
    s = sim
    node, shown = stalling
    _feed(node, s, matched_msg, static=True, wand=range(0, 12))
    node._on_work()
    assert node.session.state.name == 'COLLECTING_WAND'
    node._on_tick()
    assert shown[-1].stall == ''
    node.live.last_wand_s -= 6.0  # as if 6 s had passed without a wand frame
    node._on_tick()
    assert shown[-1].stall.startswith('no matched wand frame for 6 s: nothing from the matcher '
                                      'on /mocap/progress')  # fmt: skip
    assert shown[-1].stall.endswith(  # a replay without take records ends at its target only
        '; /mocap/session/takes: no wand take record heard: the collection ends at the frame '
        'target (12 of 300) or after collect_timeout_s (0 s; 0 = never)'
    )
    _feed(node, s, matched_msg, static=False, wand=range(12, 14))
    node._on_tick()
    assert shown[-1].stall == ''
    events = [text for _, text in read_session_log(tmp_path / 'session.log', 4).events]
    assert len(events) == 2
    assert events[0] == f'stall: {shown[-2].stall}'
    assert events[1].startswith('stall over after ') and events[1].endswith(': wand frames again')


def _feed_markers(node: CalibratorNode, obs: Any, frames: Any) -> None:
    """The cameras' raw blobs of ``frames`` through the node's marker callback, stamped at
    120 Hz (frame f at f * 8_333_333 ns)."""
    for f in frames:
        for ci, c in enumerate(CAMS):
            rows = (obs.frame == f) & (obs.cam_idx == ci)
            fo = messages.FrameObservation(
                c, int(f), int(f) * 8_333_333, obs.uv_px[rows],
                np.full(int(rows.sum()), np.nan), 1280, 1024,
            )  # fmt: skip
            node._on_markers(conv.markers_msg(fo))


def test_wand_only_from_the_node_then_refine_it(
    ros_context: Any,
    tmp_path: Path,
    matched_msg: Any,
    small_calibrator: Any,
    drawn_report: None,
    undrawn_reports: Any,
) -> None:
    """Issue 14: parameter ``mode: wand-only``: no static take, no previous calibration,
    the node calibrates from the cameras' blobs alone; a later ``refine`` (no static
    samples in that calibration) refines it from a new wand take, its world kept."""
    s = simulate_session(
        SimConfig(wand_frames=400, wand_stride=8, validation_frames=5, static_frames=1),
        np.random.default_rng(11),
    )
    a = small_calibrator(
        ros_context, tmp_path,
        {'mode': 'wand-only', 'wand_length_mm': 250.03, 'wand_frames_target': 350},
    )  # fmt: skip
    assert a.get_parameter('mode').value == 'wand-only'
    started = a._on_calibrate(StartCalibration.Request(mode=''), StartCalibration.Response())
    assert started.success and 'started wand-only' in started.message
    obs = s.wand.observations
    _feed_markers(a, obs, np.unique(obs.frame))
    a._on_work()
    assert a.session.state.name == 'PUBLISHED', a.session.message
    cal = load_yaml(tmp_path / 'calibration.yaml')
    assert cal['world_frame']['kind'] == 'camera' and cal['world_frame']['camera'] == 'cam0'
    assert 'static_samples' not in cal and cal['provenance']['mode'] == 'wand-only'
    _assert_report(tmp_path, 'airls', plots=5)
    assert 'No static object in this calibration' in (tmp_path / 'report.html').read_text()
    undrawn_reports()  # the refinement's report is not read below
    first = messages.rig_from_msg(conv.rig_msg(
        a.session.current[0], stamp_ns=0, world_frame='w', calibration_id='', method='',
        gates_passed=True, message='',
    ))  # fmt: skip
    a.destroy_node()

    b = small_calibrator(ros_context, tmp_path, {'wand_frames_target': 300})
    assert b.session.current is not None and b.session.current[1] is None
    assert b._on_calibrate(
        StartCalibration.Request(mode='refine'), StartCalibration.Response()
    ).success
    w = truth_wand_samples(s.wand)
    for i in np.flatnonzero(w.valid)[:300]:
        f = int(w.frame[i])
        _feed_markers(b, obs, [f])
        msg = matched_msg(f, w.uv_px[i], w.mask[i], s.wand.points_w_mm[i])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(f * 8_333_333, 10**9)
        b._on_matched(msg)
    b._on_work()
    assert b.session.state.name == 'PUBLISHED', b.session.message
    refined = load_yaml(tmp_path / 'calibration.yaml')
    assert refined['world_frame']['kind'] == 'camera' and 'refined' in refined['world_frame']
    assert refined['provenance']['mode'] == 'refine'
    for cam, before in zip(refined['cameras'], first.cameras, strict=True):
        assert np.linalg.norm(np.array(cam['center_mm']) - before.center_w_mm) < 5.0
    b.destroy_node()


def test_the_gates_unit_parameter_reaches_the_gates(
    ros_context: Any, tmp_path: Path, small_calibrator: Any, matched_msg: Any, sim: Any
) -> None:
    from mocap_calib.core.errors import ConfigError

    node = small_calibrator(ros_context, tmp_path / 'a', {'gates.unit': 'cm'})
    assert node.session.config.pipeline.gates.unit == 'cm'
    # and labels the lengths of errors.json, a static-only calibration's too (no gates)
    assert node._on_calibrate(
        StartCalibration.Request(mode='static-only'), StartCalibration.Response()
    ).success
    _feed(node, sim, matched_msg, static=True, wand=range(0))
    assert node.session.state.name == 'PUBLISHED', node.session.message
    errors = json.loads((tmp_path / 'a' / 'errors.json').read_text())
    assert errors['unit'] == 'cm' and 'gates' not in errors
    assert {e['unit'] for e in errors['static_stage'].values()} <= {'cm', 'px', 'deg'}
    node.destroy_node()
    with pytest.raises(ConfigError, match='gates.unit must be one of'):
        small_calibrator(ros_context, tmp_path / 'b', {'gates.unit': 'furlong'})


def test_an_unknown_mode_parameter_is_refused(
    ros_context: Any, tmp_path: Path, small_calibrator: Any
) -> None:
    from mocap_calib.core.errors import ConfigError

    with pytest.raises(ConfigError, match="parameter mode: 'wand' is not one of"):
        small_calibrator(ros_context, tmp_path, {'mode': 'wand'})


def test_a_take_record_that_claims_more_frames_than_came_is_named_in_the_stall(
    tmp_path: Path, matched_msg: Any, sim: Any, stalling: Any
) -> None:
    """The record says frames 10..409, the frames stop at 210 (a recording cut short, or
    a record that lies): the stall says how many frames the record still claims."""
    s = sim
    node, shown = stalling
    _feed(node, s, matched_msg, static=True, wand=range(0, 0))
    node._on_take(_take('wand', 10, 400))
    w = truth_wand_samples(s.wand)
    for i in range(201):  # frames 10..210
        msg = matched_msg(i, w.uv_px[i], w.mask[i], s.wand.points_w_mm[i])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod((10 + i) * 8_333_333, 10**9)
        node._on_matched(msg)
    node._on_work()
    assert node.session.state.name == 'COLLECTING_WAND'
    node.live.last_wand_s -= 6.0
    node._on_tick()
    assert (
        '; /mocap/session/takes: the wand take record claims 199 more frames after the '
        'last that came (stamp ' in shown[-1].stall
    )
    assert shown[-1].stall.endswith(
        'a recording cut short, or a record that claims more frames than it has?'
    ), shown[-1].stall


def test_the_end_of_a_replay_ends_a_take_whose_last_frames_never_came(
    ros_context: Any, tmp_path: Path, matched_msg: Any, small_calibrator: Any, sim: Any
) -> None:
    """The image demo at load 17: the take record says frames 10..409, 251 valid frames
    come and then none (the replay's tail was lost), and the calibrator waited in
    collecting_wand for frames that could not come. Now the replay's end ends the
    collection, once the matcher's progress says it took the end (its held frames went
    out) and every frame it sent has come; the calibration goes on with what was
    collected. Counts only: no clock."""
    from mocap_calib.ros.progress import REPLAY_END_TOPIC, NodeProgress

    s = sim
    node = small_calibrator(ros_context, tmp_path, {'gates.min_coverage': 0.03})
    assert node._on_calibrate(StartCalibration.Request(mode='full'),
                              StartCalibration.Response()).success  # fmt: skip
    _feed(node, s, matched_msg, static=True, wand=range(0, 0))
    node._on_take(_take('wand', 10, 400))
    w = truth_wand_samples(s.wand)
    valid = np.flatnonzero(w.valid)

    def matched(k: int) -> None:
        i = int(valid[k])
        msg = matched_msg(i, w.uv_px[i], w.mask[i], s.wand.points_w_mm[i])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod((10 + i) * 8_333_333, 10**9)
        node.progress.took('/mocap/matched')
        node._on_matched(msg)

    for k in range(250):
        matched(k)
    node._on_replay_end(None)
    node._on_work()  # no matcher progress counted the end yet: it may still hold frames
    node._matcher = (0.0, NodeProgress('matcher', received={REPLAY_END_TOPIC: 0},
                                       sent={'/mocap/matched': 250}))  # fmt: skip
    node._on_work()
    assert node.session.state.name == 'COLLECTING_WAND' and not node.session.wand_ready
    # the matcher took the end and flushed one frame it held: not yet here
    node._matcher = (0.0, NodeProgress('matcher', received={REPLAY_END_TOPIC: 1},
                                       sent={'/mocap/matched': 251}))  # fmt: skip
    node._on_work()
    assert node.session.state.name == 'COLLECTING_WAND' and not node.session.wand_ready
    matched(250)
    node._on_work()  # ends the collection, and optimises what it has
    assert node.session.state.name == 'PUBLISHED', node.session.message
    assert node.session.snapshot().wand_frames == 251
    events = [text for _, text in read_session_log(tmp_path / 'session.done', 4).events]
    assert len(events) == 1 and events[0].startswith(
        'wand collection ended early: the replayed recording ended and every frame of it was '
        'matched (the wand take record claims '
    ), events
    assert events[0].endswith('): 251 of 300 wand frames collected')
    node.destroy_node()
