"""Bags: Jazzy rosbag2 MCAP layout, round trips of every type, errors, sessions.

No ROS needed here: bags are written and read with rosbags + mcap (the rclpy side is in
test/ros/test_replay_record.py).
"""

from __future__ import annotations

import dataclasses
import json
import os
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from mocap_calib.core.errors import BagError, ConfigError
from mocap_calib.io import bags
from mocap_calib.io.bags.format import QosSpec
from mocap_calib.io.bags.reader import BagReader
from mocap_calib.io.bags.writer import BagWriter
from mocap_calib.io.typestore import MSG_PACKAGE, find_msg_dir, make_typestore, msg_dir_candidates
from mocap_calib.lab.session_bag import write_session_bag
from mocap_calib.lab.simulate import SimConfig, simulate_session

ROOT = Path(__file__).resolve().parents[2]
PROJECT_TYPES = [
    f'{MSG_PACKAGE}/msg/{p.stem}' for p in sorted((ROOT / 'msg_defs' / 'msg').glob('*.msg'))
]
STANDARD_TYPES = [
    'sensor_msgs/msg/Image',
    'sensor_msgs/msg/CameraInfo',
    'std_msgs/msg/String',
    'tf2_msgs/msg/TFMessage',
]
T0 = 1_700_000_000_000_000_000

# --------------------------------------------------------------------------- helpers

_NUMPY = {
    'bool': np.bool_, 'int8': np.int8, 'uint8': np.uint8, 'byte': np.uint8, 'char': np.uint8,
    'int16': np.int16, 'uint16': np.uint16, 'int32': np.int32, 'uint32': np.uint32,
    'int64': np.int64, 'uint64': np.uint64, 'float32': np.float32, 'float64': np.float64,
}  # fmt: skip


def _scalar(kind: str, k: int) -> Any:
    if kind == 'string':
        return f's{k}-ä'
    if kind == 'bool':
        return True
    if kind.startswith('float'):
        return 0.25 + k
    return 3 + k


def make_msg(store: Any, msgtype: str, k: int = 1) -> Any:
    """A message with every field set to a non-default value (seeded by ``k``)."""
    _, fields = store.fielddefs[msgtype]
    values = {}
    for i, (name, (node, detail)) in enumerate(fields):
        j = k + i
        if node == 1:  # BASE
            values[name] = _scalar(detail[0], j)
        elif node == 2:  # NAME
            values[name] = make_msg(store, detail, j)
        else:  # ARRAY (3) or SEQUENCE (4)
            (sub_node, sub_detail), n = detail
            n = n if node == 3 else 3
            if sub_node == 2:
                values[name] = [make_msg(store, sub_detail, j + m) for m in range(n)]
            elif sub_detail[0] == 'string':
                values[name] = [_scalar('string', j + m) for m in range(n)]
            else:
                dtype = _NUMPY[sub_detail[0]]
                values[name] = (
                    (np.arange(n) % 2 == 0)
                    if dtype is np.bool_
                    else (
                        np.arange(j, j + n).astype(dtype)
                        + (0.5 if dtype in (np.float32, np.float64) else 0)
                    ).astype(dtype)
                )
    return store.types[msgtype](**values)


def plain(obj: Any) -> Any:
    """Nested lists / dicts / floats of a rosbags (or rclpy) message, for comparison."""
    if dataclasses.is_dataclass(obj):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if hasattr(obj, 'get_fields_and_field_types'):
        return {n: plain(getattr(obj, n)) for n in obj.get_fields_and_field_types()}
    if isinstance(obj, np.ndarray | list | tuple) or type(obj).__name__ == 'array':
        return [plain(x) for x in obj]
    if isinstance(obj, bytes):
        return list(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def small_session(**kw: Any) -> Any:
    cfg = dict(static_frames=4, wand_frames=30, validation_frames=12)
    cfg.update(kw)
    return simulate_session(SimConfig(preset='paper4', **cfg), np.random.default_rng(7))


def write_strings(path: Path, n: int = 5, *, topic: str = '/chatter', **kw: Any) -> list[Any]:
    store = make_typestore()
    msgs = [store.types['std_msgs/msg/String'](data=f'hello {i}') for i in range(n)]
    with BagWriter(path, **kw) as bag:
        bag.add_topic(topic, 'std_msgs/msg/String')
        for i, m in enumerate(msgs):
            bag.write_message(topic, T0 + i * 10_000_000, m)
    return msgs


# --------------------------------------------------------------------------- types


def test_project_type_hashes_equal_rosidl() -> None:
    """rosbags' RIHS01 of the parsed .msg == what rosidl generated for the built package."""
    share = [p for p in msg_dir_candidates()[1:] if list(p.glob('*.json'))]
    if not share:
        pytest.skip('mocap_calib_msgs is not built/installed (./run setup)')
    store = make_typestore()
    for msgtype in PROJECT_TYPES:
        name = msgtype.rsplit('/', 1)[1]
        data = json.loads((share[0] / f'{name}.json').read_text(encoding='utf-8'))
        expected = next(h['hash_string'] for h in data['type_hashes'] if h['type_name'] == msgtype)
        assert store.hash_rihs01(msgtype) == expected, msgtype


def test_msg_dir_source_checkout_then_share(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    assert find_msg_dir() == ROOT / 'msg_defs' / 'msg'
    prefix = tmp_path / 'prefix'
    share = prefix / 'share' / MSG_PACKAGE / 'msg'
    share.mkdir(parents=True)
    for p in (ROOT / 'msg_defs' / 'msg').glob('*.msg'):
        (share / p.name).write_text(p.read_text(encoding='utf-8'), encoding='utf-8')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert share in msg_dir_candidates()
    assert find_msg_dir(share) == share
    assert 'mocap_calib_msgs/msg/MarkerObservations' in make_typestore(share).types
    with pytest.raises(ConfigError, match=r'no \.msg files'):
        find_msg_dir(tmp_path)


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_round_trip_every_type(tmp_path: Path, compression: str) -> None:
    store = make_typestore()
    types = PROJECT_TYPES + STANDARD_TYPES
    written = {}
    out = tmp_path / 'all'
    with BagWriter(out, compression=compression) as bag:
        for i, msgtype in enumerate(types):
            topic = f'/t{i}'
            bag.add_topic(topic, msgtype)
            written[topic] = [make_msg(store, msgtype, k) for k in (1, 2)]
            for k, msg in enumerate(written[topic]):
                bag.write_message(topic, T0 + 1000 * i + k, msg)
    for path in (out, out / 'all_0.mcap'):  # bag directory and bare MCAP file
        got: dict[str, list[Any]] = {}
        for m in bags.iter_messages(path):
            got.setdefault(m.topic, []).append(m.message)
        assert set(got) == set(written)
        for topic, msgs in written.items():
            assert [plain(m) for m in got[topic]] == [plain(m) for m in msgs], topic
    raw = {m.topic: m.message for m in bags.iter_messages(out, ['/t0'], raw=True)}
    assert raw['/t0'] == bytes(store.serialize_cdr(written['/t0'][1], types[0]))


def test_layout_is_what_jazzy_writes(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    out = tmp_path / 'layout'
    write_strings(out, 3)
    assert sorted(p.name for p in out.iterdir()) == ['layout_0.mcap', 'metadata.yaml']
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == ['layout_0.mcap']
    assert meta['message_count'] == 3 and meta['files'][0]['message_count'] == 3
    assert meta['duration']['nanoseconds'] == 20_000_000
    assert meta['starting_time']['nanoseconds_since_epoch'] == T0
    assert meta['compression_format'] == '' and meta['compression_mode'] == ''
    assert meta['ros_distro'] == 'jazzy'
    topic = meta['topics_with_message_count'][0]['topic_metadata']
    assert topic['serialization_format'] == 'cdr'
    assert topic['type_description_hash'].startswith('RIHS01_')
    qos = topic['offered_qos_profiles'][0]
    assert qos['reliability'] == 'reliable' and qos['history'] == 'keep_last'
    assert qos['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    with (out / 'layout_0.mcap').open('rb') as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == 'ros2'
        (schema,) = summary.schemas.values()
        assert schema.name == 'std_msgs/msg/String' and schema.encoding == 'ros2msg'
        assert schema.data.decode().strip() == 'string data'
        (channel,) = summary.channels.values()
        assert channel.message_encoding == 'cdr'
        assert channel.metadata['topic_type_hash'] == topic['type_description_hash']
        assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0] == qos
        assert summary.statistics.message_count == 3
        assert all(c.compression == 'zstd' for c in summary.chunk_indexes)
        (record,) = list(reader.iter_metadata())
        assert record.name == 'rosbag2'
        assert yaml.safe_load(record.metadata['serialized_metadata'])['message_count'] == 3
    info = bags.bag_info(out)
    assert info.topics[0].qos == (QosSpec(),)
    assert (info.start_ns, info.end_ns, info.message_count) == (T0, T0 + 20_000_000, 3)


def test_embedded_definitions_include_dependencies(tmp_path: Path) -> None:
    out = tmp_path / 'deps'
    store = make_typestore()
    with BagWriter(out) as bag:
        bag.add_topic('/m', 'mocap_calib_msgs/msg/MatchedFrame')
        bag.write_message('/m', T0, make_msg(store, 'mocap_calib_msgs/msg/MatchedFrame'))
    with BagReader(out) as reader:
        conn = reader._reader.connections[0]
        assert 'MSG: mocap_calib_msgs/MatchedMarker' in conn.msgdef.data
        assert 'MSG: std_msgs/Header' in conn.msgdef.data


def test_streaming_keeps_memory_bounded(tmp_path: Path) -> None:
    """Reading a bag of 40 chunks holds about one chunk, not the bag."""
    store = make_typestore()
    image = store.types['sensor_msgs/msg/Image']
    header = store.types['std_msgs/msg/Header']
    rng = np.random.default_rng(0)
    out = tmp_path / 'big'
    with BagWriter(out, chunk_size=200_000) as bag:
        bag.add_topic('/img', 'sensor_msgs/msg/Image')
        for i in range(80):
            data = rng.integers(0, 255, 100_000, dtype=np.uint8)
            msg = image(header=header(stamp=store.types['builtin_interfaces/msg/Time'](
                sec=i, nanosec=0), frame_id='c'), height=100, width=1000, encoding='mono8',
                is_bigendian=0, step=1000, data=data)  # fmt: skip
            bag.write_message('/img', T0 + i, msg)
    total = (out / 'big_0.mcap').stat().st_size
    assert total > 7_000_000
    tracemalloc.start()
    n = sum(1 for _ in bags.iter_messages(out))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert n == 80
    assert peak < total / 5, f'peak {peak} bytes while reading a {total}-byte bag'


def test_topic_filters_and_patterns(tmp_path: Path) -> None:
    info = write_session_bag(tmp_path / 's', small_session(), compression='lz4')
    names = [t.name for t in info.topics]
    assert names[0] == bags.TAKES_TOPIC
    got = {m.topic for m in bags.iter_messages(tmp_path / 's', ['/mocap/cam[01]/markers'])}
    assert got == {'/mocap/cam0/markers', '/mocap/cam1/markers'}


# --------------------------------------------------------------------------- errors


def test_truncated_bag_names_file_and_topic(tmp_path: Path) -> None:
    out = tmp_path / 'cut'
    write_strings(out, 50)
    mcap = out / 'cut_0.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(
        BagError,
        match=r"cut_0\.mcap: cannot read the bag \(topic '/chatter'\).*"
        r'truncated or damaged',
    ):
        list(bags.iter_messages(out, ['/chatter']))


def test_empty_bags(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'empty') as bag:
        bag.add_topic('/chatter', 'std_msgs/msg/String')
    with pytest.raises(
        BagError,
        match=r"empty: empty bag, no messages \(topic '/chatter'; "
        r"topics: \['/chatter'\]\)",
    ):
        list(bags.iter_messages(tmp_path / 'empty', ['/chatter']))
    assert bags.bag_info(tmp_path / 'empty').message_count == 0  # info allows empty bags
    (tmp_path / 'zero.mcap').write_bytes(b'')
    with pytest.raises(BagError, match=r"zero\.mcap: empty file \(0 bytes\).*topic '/x'"):
        list(bags.iter_messages(tmp_path / 'zero.mcap', ['/x']))


def test_missing_topic(tmp_path: Path) -> None:
    write_strings(tmp_path / 'b')
    with pytest.raises(BagError, match=r"b: no topic '/nope' in the bag \(topics: \['/chatter'\]"):
        list(bags.iter_messages(tmp_path / 'b', ['/nope']))
    with pytest.raises(BagError, match=r"no topic '/mocap/\*/markers'"):
        BagReader(tmp_path / 'b', topics=['/mocap/*/markers']).open()


def test_unknown_type_and_embedded_definition(tmp_path: Path) -> None:
    store = make_typestore()
    cdr = bytes(
        store.serialize_cdr(store.types['std_msgs/msg/String'](data='x'), 'std_msgs/msg/String')
    )
    with BagWriter(tmp_path / 'u') as bag:
        bag.add_topic('/odd', 'foo_msgs/msg/Bar', msgdef='', type_hash='')
        bag.add_topic('/known_by_bag', 'foo_msgs/msg/Baz', msgdef='string data', type_hash='')
        bag.write('/odd', T0, cdr)
        bag.write('/known_by_bag', T0 + 1, cdr)
    with pytest.raises(
        BagError, match=r"u: topic '/odd': unknown message type 'foo_msgs/msg/Bar'"
    ):
        list(bags.iter_messages(tmp_path / 'u', ['/odd']))
    assert [m.message for m in bags.iter_messages(tmp_path / 'u', ['/odd'], raw=True)] == [cdr]
    (m,) = bags.iter_messages(tmp_path / 'u', ['/known_by_bag'])
    assert m.msgtype == 'foo_msgs/msg/Baz' and m.message.data == 'x'
    with pytest.raises(BagError, match=r"topic '/odd': unknown message type 'foo_msgs/msg/Bar'"):
        with BagWriter(tmp_path / 'u2') as bag:
            bag.add_topic('/odd', 'foo_msgs/msg/Bar')
    assert not (tmp_path / 'u2').exists()


def test_definition_mismatch_is_refused(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'h') as bag:
        bag.add_topic('/c', 'std_msgs/msg/String', type_hash='RIHS01_' + '0' * 64)
        bag.write_message('/c', T0, make_typestore().types['std_msgs/msg/String'](data='x'))
    with pytest.raises(
        BagError,
        match=r"topic '/c': std_msgs/msg/String was recorded with "
        r'another definition',
    ):
        list(bags.iter_messages(tmp_path / 'h'))


def test_not_mcap(tmp_path: Path) -> None:
    (tmp_path / 'text.mcap').write_text('hello, not a bag\n')
    with pytest.raises(
        BagError,
        match=r"text\.mcap: not an MCAP file \(starts with b'hello, n'.*"
        r"topic '/chatter'",
    ):
        list(bags.iter_messages(tmp_path / 'text.mcap', ['/chatter']))
    (tmp_path / 'old.mcap').write_bytes(b'SQLite format 3\x00' + bytes(100))
    with pytest.raises(BagError, match=r'sqlite3 rosbag2 file.*ros2 bag convert'):
        bags.bag_info(tmp_path / 'old.mcap')
    sq = tmp_path / 'sq'
    sq.mkdir()
    (sq / 'metadata.yaml').write_text(
        yaml.safe_dump(
            {'rosbag2_bagfile_information': {'version': 5, 'storage_identifier': 'sqlite3'}}
        )
    )
    with pytest.raises(BagError, match=r"sq: storage 'sqlite3', mocap_calib reads MCAP bags only"):
        bags.bag_info(sq)
    with pytest.raises(BagError, match=r'nothing: no such bag'):
        bags.bag_info(tmp_path / 'nothing')


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match='boom'):
        with BagWriter(tmp_path / 'w') as bag:
            bag.add_topic('/chatter', 'std_msgs/msg/String')
            bag.write('/chatter', T0, b'\x00\x01\x00\x00\x02\x00\x00\x00x\x00')
            raise RuntimeError('boom')
    assert list(tmp_path.iterdir()) == []
    write_strings(tmp_path / 'kept')
    before = sorted((p.name, p.stat().st_mtime_ns) for p in (tmp_path / 'kept').iterdir())
    with pytest.raises(BagError, match=r'kept: exists already, not overwriting'):
        BagWriter(tmp_path / 'kept')
    assert sorted((p.name, p.stat().st_mtime_ns) for p in (tmp_path / 'kept').iterdir()) == before
    with pytest.raises(BagError, match=r"topic '/nope' was not added"):
        with BagWriter(tmp_path / 'w2') as bag:
            bag.write('/nope', T0, b'')
    assert sorted(p.name for p in tmp_path.iterdir()) == ['kept']


def test_recover_a_recording_killed_hard(tmp_path: Path) -> None:
    """A non-atomic writer that flushed, then died: the flushed chunks are recovered."""
    store = make_typestore()
    out = tmp_path / 'rec'
    writer = BagWriter(out, atomic=False)
    writer.add_topic(
        '/chatter', 'std_msgs/msg/String', qos=[QosSpec(durability='transient_local')]
    )
    for i in range(30):
        writer.write_message('/chatter', T0 + i, store.types['std_msgs/msg/String'](data=str(i)))
        if i in (9, 19):
            writer.flush()
    writer._fh.close()  # killed: no summary, no footer, no metadata.yaml
    with pytest.raises(
        BagError,
        match=r"rec_0\.mcap: cannot read the bag \(topic '/chatter'\).*"
        'recover_bag',
    ):
        list(bags.iter_messages(out, ['/chatter']))
    info = bags.recover_bag(out)
    assert info.path == tmp_path / 'rec_recovered'
    assert info.topics[0].qos[0].durability == 'transient_local'
    assert [m.message.data for m in bags.iter_messages(info.path)] == [str(i) for i in range(20)]


# --------------------------------------------------------------------------- sessions


def test_session_bag_round_trip(tmp_path: Path) -> None:
    session = small_session()
    info = write_session_bag(tmp_path / 'sess', session, rate_hz=120.0)
    takes = [session.static, session.wand, *session.validation]
    n_frames = sum(t.points_w_mm.shape[0] for t in takes)
    assert info.topic('/mocap/cam0/markers').message_count == n_frames
    assert info.topic(bags.TAKES_TOPIC).message_count == len(takes)
    assert info.custom_data['mocap_calib/takes'] == 'static, wand, val390, val500'
    got = bags.read_session_bag(tmp_path / 'sess')
    assert list(got) == [t.name for t in takes]
    for take in takes:
        a, b = take.observations, got[take.name]
        assert b.camera_names == a.camera_names == session.rig.names
        np.testing.assert_array_equal(b.frame, a.frame)
        np.testing.assert_array_equal(b.cam_idx, a.cam_idx)
        np.testing.assert_array_equal(b.uv_px, a.uv_px)
    # Stamps: 120 Hz, one per frame for all cameras; frame_index continuous across takes.
    stamps: dict[int, set[int]] = {}
    records = []
    for m in bags.iter_messages(tmp_path / 'sess'):
        if m.topic == bags.TAKES_TOPIC:
            records.append(bags.TakeRecord.from_yaml(m.message.data, source='test'))
            continue
        s = m.message.header.stamp
        stamp = s.sec * 1_000_000_000 + s.nanosec
        assert stamp == m.log_time_ns
        assert m.message.camera_name == m.topic.split('/')[2]
        assert m.message.header.frame_id == f'{m.message.camera_name}_optical_frame'  # REP 105
        stamps.setdefault(int(m.message.frame_index), set()).add(stamp)
    assert sorted(stamps) == list(range(n_frames))
    assert all(len(v) == 1 for v in stamps.values())
    t = np.array([min(stamps[f]) for f in range(n_frames)], dtype=np.int64)
    np.testing.assert_allclose(np.diff(t - t[0]), 1e9 / 120.0, atol=1.0)
    assert [(r.name, r.first_frame, r.frame_count) for r in records] == [
        ('static', 0, 4), ('wand', 4, 30), ('val390', 34, 12), ('val500', 46, 12)]  # fmt: skip
    assert records[1].wand_length_mm == pytest.approx(250.03) and records[0].wand_length_mm is None


def test_image_session_and_detector_hook(tmp_path: Path) -> None:
    from scipy import ndimage

    session = small_session(static_frames=1, wand_frames=2, validation_frames=0,
                            validation_lengths_mm=(), ghost_rate=0.0)  # fmt: skip
    write_session_bag(tmp_path / 'img', session, images=True, markers=False)
    info = bags.bag_info(tmp_path / 'img')
    image_topic = info.topic('/mocap/cam0/image_raw')
    assert image_topic.msgtype == 'sensor_msgs/msg/Image' and image_topic.message_count == 3
    # The driver's camera_info beside every image: same header, size; uncalibrated (K 0).
    info_topic = info.topic('/mocap/cam0/camera_info')
    assert info_topic.msgtype == 'sensor_msgs/msg/CameraInfo' and info_topic.message_count == 3
    pairs: dict[str, list[Any]] = {}
    for m in bags.iter_messages(
        tmp_path / 'img', ['/mocap/cam1/image_raw', '/mocap/cam1/camera_info']
    ):
        pairs.setdefault(m.topic.rsplit('/', 1)[1], []).append(m.message)
    for image, cam_info in zip(pairs['image_raw'], pairs['camera_info'], strict=True):
        assert (cam_info.header.stamp, cam_info.header.frame_id) == (
            image.header.stamp, image.header.frame_id)  # fmt: skip
        assert (cam_info.width, cam_info.height) == (image.width, image.height) != (0, 0)
        assert not np.any(cam_info.k) and cam_info.binning_x == 0 and cam_info.roi.width == 0
    with pytest.raises(
        BagError,
        match=r'img: the bag has images only \(4 image topics\); pass '
        'detector=',
    ):
        bags.read_session_bag(tmp_path / 'img')

    def detector(image: np.ndarray, camera: str) -> np.ndarray:
        labels, n = ndimage.label(image > 110)
        centres = ndimage.center_of_mass(image.astype(float) - 20.0, labels, range(1, n + 1))
        return np.array([(c, r) for r, c in centres]).reshape(-1, 2)

    got = bags.read_session_bag(tmp_path / 'img', detector=detector)
    assert list(got) == ['static', 'wand']
    for take in (session.static, session.wand):
        truth, det = take.observations, got[take.name]
        assert len(det) > 0.8 * len(truth)
        for f, c, uv in zip(det.frame, det.cam_idx, det.uv_px, strict=True):
            same = truth.uv_px[(truth.frame == f) & (truth.cam_idx == c)]
            assert np.min(np.linalg.norm(same - uv, axis=1)) < 0.5


def test_image_session_with_saturated_blobs_and_reflections(tmp_path: Path) -> None:
    """Over-exposed blobs clip to 255 and the detector flags them; static reflections are
    imaged in every frame; without the option no pixel saturates."""
    from mocap_calib.core.detection.config import DetectorConfig
    from mocap_calib.core.detection.detector import detect_markers
    from mocap_calib.io.messages import image_from_msg

    kw: dict[str, Any] = dict(
        static_frames=2,
        wand_frames=0,
        validation_frames=0,
        validation_lengths_mm=(),
        ghost_rate=0.0,
        reflections=1,
    )
    session = small_session(**kw)
    refl_truth = session.static.observations.take(session.static.truth_marker < 0)
    assert len(refl_truth) == 2 * 4  # one reflection per camera and frame
    for fraction, name in ((0.0, 'plain'), (0.5, 'sat')):
        write_session_bag(
            tmp_path / name,
            session,
            images=True,
            markers=False,
            image_noise_sigma=3.0,
            image_saturated_fraction=fraction,
        )
    counts = {}
    for name in ('plain', 'sat'):
        full = flagged = blobs = 0
        for m in bags.iter_messages(tmp_path / name):
            if m.topic.endswith('/image_raw'):
                image = image_from_msg(m.message)
                full += int((image == 255).sum())
                det = detect_markers(image, DetectorConfig())
                flagged += int(det.saturated.sum())
                blobs += len(det)
        counts[name] = (full, flagged, blobs)
    assert counts['plain'][:2] == (0, 0)
    assert counts['sat'][0] > 0 and 0 < counts['sat'][1] < counts['sat'][2]
    assert counts['sat'][2] == counts['plain'][2] >= len(session.static.observations) - 4
    with pytest.raises(BagError, match=r'image_saturated_fraction must be in \[0, 1\], got 1.5'):
        write_session_bag(tmp_path / 'x', session, images=True, image_saturated_fraction=1.5)


def test_session_writer_refuses_and_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=r'rate_hz must be > 0'):
        write_session_bag(tmp_path / 'x', small_session(), rate_hz=0.0)
    with pytest.raises(BagError, match=r'nothing to write'):
        write_session_bag(tmp_path / 'x', small_session(), markers=False)
    assert not os.listdir(tmp_path)
