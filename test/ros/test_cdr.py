"""The serialized readers and writers (io/cdr.py) against rclpy's own serialization."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('mocap_calib_msgs.msg')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from mocap_calib.core.errors import ObservationError  # noqa: E402
from mocap_calib.core.matching.config import MatcherConfig  # noqa: E402
from mocap_calib.core.matching.streaming import Matcher  # noqa: E402
from mocap_calib.core.observations import Observations  # noqa: E402
from mocap_calib.io import cdr, messages  # noqa: E402
from mocap_calib.lab.simulate import SimConfig, simulate_session  # noqa: E402
from mocap_calib.ros import conversions as conv  # noqa: E402


def _markers(n: int, *, name: str = 'cam0', frame_id: str = '', sizes: bool = True) -> Any:
    rng = np.random.default_rng(n)
    m = msgs.MarkerObservations(
        camera_name=name, frame_index=2**40 + n, image_width=1280, image_height=1024
    )
    m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000 + n, 123_456_789
    m.header.frame_id = frame_id
    m.u_px = rng.uniform(0, 1279, n).tolist()
    m.v_px = rng.uniform(0, 1023, n).tolist()
    if sizes:
        m.size_px = rng.uniform(1, 9, n).astype(np.float32).tolist()
        m.intensity = rng.uniform(0, 255, n).astype(np.float32).tolist()
    return m


def _same(a: messages.FrameObservation, b: messages.FrameObservation) -> None:
    assert (a.camera_name, a.frame_index, a.stamp_ns) == (b.camera_name, b.frame_index, b.stamp_ns)
    assert (a.width_px, a.height_px) == (b.width_px, b.height_px)
    np.testing.assert_array_equal(a.uv_px, b.uv_px)
    np.testing.assert_array_equal(a.size_px, b.size_px)


@pytest.mark.parametrize('n', [0, 1, 2, 3, 17])
@pytest.mark.parametrize(
    ('name', 'frame_id'), [('cam0', ''), ('c', 'cam0_optical'), ('k9x', 'ab')]
)
def test_serialized_markers_read_as_the_typed_message(n: int, name: str, frame_id: str) -> None:
    m = _markers(n, name=name, frame_id=frame_id, sizes=n != 2)
    _same(cdr.observation_from_cdr(serialize_message(m)), messages.observation_from_msg(m))


def test_serialized_markers_refused_as_the_typed_ones_naming_the_topic() -> None:
    m = _markers(3)
    m.v_px = [1.0, 2.0]
    for read in (
        lambda: messages.observation_from_msg(m, topic='/mocap/cam0/markers'),
        lambda: cdr.observation_from_cdr(serialize_message(m), topic='/mocap/cam0/markers'),
    ):
        with pytest.raises(ObservationError, match=r'/mocap/cam0/markers: camera .cam0. frame'):
            read()
    data = serialize_message(_markers(3))
    with pytest.raises(ObservationError, match='/t: serialized message truncated'):
        cdr.observation_from_cdr(data[:40], topic='/t')
    with pytest.raises(ObservationError, match='not little-endian CDR'):
        cdr.observation_from_cdr(b'\x00\x00' + data[2:], topic='/t')


def test_one_reader_for_bytes_and_messages_naming_the_topic() -> None:
    """read_observation gives the same observation for the bytes and the message, and a
    refused message names its topic (the camera's, when none is given)."""
    m = _markers(3, name='cam2')
    _same(cdr.read_observation(serialize_message(m)), cdr.read_observation(m))
    m.u_px = [1.0, float('nan'), 3.0]
    for msg, topic in ((m, ''), (m, '/mocap/cam2/markers'), (serialize_message(m), '/x/cam2/m')):
        where = topic or '/mocap/cam2/markers'
        with pytest.raises(ObservationError, match=f'{where}: camera .cam2. frame .*non-finite'):
            cdr.read_observation(msg, topic=topic)
    assert cdr.topic_camera('/mocap/cam7/markers') == 'cam7'
    assert cdr.topic_camera('markers') == ''


def test_every_truncation_of_serialized_markers_is_refused() -> None:
    """The one-pass reader refuses each prefix of a message as truncated, naming the topic."""
    data = bytes(serialize_message(_markers(3, frame_id='optical')))
    for n in range(2, len(data)):
        with pytest.raises(ObservationError, match='/t: serialized message truncated'):
            cdr.observation_from_cdr(data[:n], topic='/t')


def test_serialized_matched_frames_read_back_as_the_typed_writer_writes_them() -> None:
    session = simulate_session(
        SimConfig(preset='paper4', wand_frames=40, validation_frames=1, static_frames=1),
        np.random.default_rng(3),
    )
    rig, obs = session.rig, session.wand.observations
    matcher = Matcher(rig, MatcherConfig())
    kinds: set[tuple[bool, bool]] = set()
    for f in np.unique(obs.frame).tolist():
        sel = obs.frame == f
        frame_obs = Observations(
            obs.camera_names, obs.frame[sel], obs.cam_idx[sel], obs.uv_px[sel], obs.label[sel]
        )
        result = matcher.push(frame_obs, frame=f)
        stamp = 10**9 * 7 + 1234 * f
        typed = conv.matched_frame_msg(result, stamp_ns=stamp, world_frame='world')
        raw = deserialize_message(
            cdr.matched_frame_cdr(result, stamp_ns=stamp, world_frame='world'), msgs.MatchedFrame
        )
        assert raw == typed, f'frame {f}'
        kinds.update((bool(any(m.filled)), bool(m.position_valid)) for m in typed.markers)
    assert (False, True) in kinds  # measured markers were written


def _view_fields(x: Any) -> Any:
    """A message or a MatchedFrameView as plain values, field by field (message order)."""
    if isinstance(x, str | bytes | bool | int | float):
        return x
    if isinstance(x, list | tuple) or hasattr(x, 'tolist'):
        return [_view_fields(v) for v in x]
    fields = getattr(x, 'get_fields_and_field_types', None)
    names = list(fields()) if fields else list(x.__slots__)
    return {n: _view_fields(getattr(x, n)) for n in names}


def _matched_results() -> list[Any]:
    """Matcher results of a simulated take (30 frames)."""
    session = simulate_session(
        SimConfig(preset='paper4', wand_frames=30, validation_frames=1, static_frames=1),
        np.random.default_rng(5),
    )
    rig, obs = session.rig, session.wand.observations
    matcher = Matcher(rig, MatcherConfig())
    return [
        matcher.push(
            Observations(
                obs.camera_names, obs.frame[sel], obs.cam_idx[sel], obs.uv_px[sel], obs.label[sel]
            ),
            frame=f,
        )
        for f in np.unique(obs.frame).tolist()
        for sel in [obs.frame == f]
    ]


def _matched_msgs() -> list[Any]:
    """Typed MatchedFrame messages of a simulated take, and hand-made edge cases: no
    markers, a marker with empty sequences, a header frame id of odd length."""
    out = [
        conv.matched_frame_msg(r, stamp_ns=10**9 * 5 + 77 * r.frame, world_frame='w')
        for r in _matched_results()
    ]
    empty = msgs.MatchedFrame(frame_index=2**41, camera_names=['a', 'bcd'], wand_valid=False)
    empty.header.frame_id = 'world_xyz'
    odd = msgs.MatchedFrame(frame_index=3, camera_names=['cam0'], blobs_total=7, wand_valid=True)
    odd.markers = [
        msgs.MatchedMarker(track_id=9, reprojection_rms_px=0.25, position_valid=True),
        msgs.MatchedMarker(
            track_id=2**31, camera_indices=[0], u_px=[1.5], v_px=[2.5], filled=[True]
        ),
    ]
    odd.markers[0].position_mm.x = -3.0
    return [*out, empty, odd]


def test_serialized_matched_frames_read_as_the_typed_message() -> None:
    """matched_frame_from_cdr gives the typed message's fields, for rclpy's serialization
    and ours (matched_frame_cdr), and the readers of io/messages give the same results."""
    frames = _matched_msgs()
    assert any(m.wand_valid for m in frames) and any(not m.wand_valid for m in frames)
    for msg in frames:
        view = cdr.read_matched_frame(serialize_message(msg), topic='/mocap/matched')
        assert isinstance(view, cdr.MatchedFrameView)
        assert _view_fields(view) == _view_fields(msg), msg.frame_index
        if msg.wand_valid and len([m for m in msg.markers if m.position_valid]) == 2:
            for a, b in zip(
                messages.wand_sample_from_matched(view, msg.camera_names),
                messages.wand_sample_from_matched(msg, msg.camera_names),
                strict=True,
            ):
                np.testing.assert_array_equal(a, b)
    assert cdr.read_matched_frame(frames[0]) is frames[0]  # a message object as it is


def test_every_truncation_of_a_serialized_matched_frame_is_refused() -> None:
    """Each prefix of our writer's bytes (exactly the message: rclpy's serialization may
    carry trailing bytes, which are read past) is refused, naming the topic."""
    result = next(r for r in _matched_results() if r.stats.wand_valid)
    data = cdr.matched_frame_cdr(result, stamp_ns=1, world_frame='world')
    assert cdr.matched_frame_from_cdr(data).wand_valid
    for n in range(2, len(data)):
        with pytest.raises(ObservationError, match='/mocap/matched: serialized message truncated'):
            cdr.matched_frame_from_cdr(data[:n], topic='/mocap/matched')
    with pytest.raises(ObservationError, match='/mocap/matched: .*not little-endian CDR'):
        cdr.matched_frame_from_cdr(b'\x00\x00' + data[2:], topic='/mocap/matched')
