"""Property-based fuzzing of every reader of outside data: only MocapCalibError comes out.

Small runs here (the suite's budget); ``bench/fuzz.py`` runs the same kind of mutation
fuzz for longer and prints its figures. Each target gets valid inputs mutated by
hypothesis-chosen edits (bit flips, deletions, inserted tokens, truncation, duplicated
chunks) or generated structurally (mappings of wrong types, messages of odd arrays).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocap_calib.core.errors import BagError, MocapCalibError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.core.session import CalibrationSession, SessionConfig, State
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.io.csvfiles import format_rows, read_observations, write_observations
from mocap_calib.io.session_log import SessionLog, read_session_log
from mocap_calib.io.yamlfiles import (
    read_calibration,
    rig_from_mapping,
    rig_to_mapping,
    write_calibration,
)
from mocap_calib.lab.simulate import SimConfig, SimSession, simulate_session

FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
TOKENS = [b'nan', b'inf', b'-inf', b'1e309', b'-1', b'', b'\x00', b',', b'\n', b'"', b'\xff',
          b'99999999999999999999999', b'[', b']', b'{', b':', b'- ', b'!!', b'&a', b'*a',
          b'\r\n', b'cam9', b'..', b'\xef\xbb\xbf']  # fmt: skip

Edit = tuple[int, float, int, bytes]
EDITS = st.lists(
    st.tuples(st.integers(0, 5), st.floats(0, 1), st.integers(0, 255), st.sampled_from(TOKENS)),
    min_size=1,
    max_size=4,
)


def mutate(data: bytes, edits: list[Edit]) -> bytes:
    """Apply hypothesis-chosen edits: (op, position 0..1, byte, token)."""
    buf = bytearray(data)
    for op, where, byte, token in edits:
        n = len(buf)
        i = min(int(where * n), max(n - 1, 0))
        if op == 0 and n:
            buf[i] ^= 1 << (byte % 8)
        elif op == 1 and n:
            buf[i] = byte
        elif op == 2 and n:
            del buf[i : i + 1 + byte % 16]
        elif op == 3:
            buf[i:i] = token
        elif op == 4 and n:
            del buf[i:]
        elif op == 5 and n:
            buf[i:i] = buf[i : i + 1 + byte % 64]
    return bytes(buf)


def only_our_errors(call: Callable[[], object]) -> None:
    """``call()`` returns or raises a MocapCalibError; anything else fails the test."""
    try:
        call()
    except MocapCalibError:
        pass


@pytest.fixture(scope='module')
def small() -> SimSession:
    return simulate_session(
        SimConfig(static_frames=3, wand_frames=8, validation_frames=0, validation_lengths_mm=()),
        np.random.default_rng(0),
    )


# ------------------------------------------------------------------------------ CSV


@FUZZ
@given(edits=EDITS)
def test_csv_reader_mutations(small: SimSession, tmp_path: Path, edits: list[Edit]) -> None:
    seed = format_rows(small.static.observations.take(np.arange(30))).encode()
    path = tmp_path / 'm.csv'
    path.write_bytes(mutate(seed, edits))
    only_our_errors(lambda: read_observations(path))
    only_our_errors(
        lambda: read_observations(
            path, camera_names=small.rig.names, image_sizes_px=[(1280, 1024)] * 4
        )
    )


CELL = st.one_of(
    st.integers(-(2**70), 2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=6),
    st.sampled_from(['cam0', 'cam1', '0', '3', '9', '', ' ', '\u00b2', '\u0663']),
)


@FUZZ
@given(
    header=st.permutations(['frame', 'camera', 'u', 'v', 'label']).map(lambda h: h[:4]),
    rows=st.lists(st.lists(CELL, min_size=3, max_size=6), max_size=6),
)
def test_csv_reader_generated_tables(
    tmp_path: Path, header: list[str], rows: list[list[str]]
) -> None:
    import csv

    path = tmp_path / 'g.csv'
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    only_our_errors(lambda: read_observations(path))


@FUZZ
@given(
    n=st.integers(1, 30),
    data=st.data(),
)
def test_csv_round_trip_is_exact(tmp_path: Path, n: int, data: st.DataObject) -> None:
    coords = st.floats(-0.5, 1279.5, allow_nan=False)
    frame = np.array(data.draw(st.lists(st.integers(0, 2**40), min_size=n, max_size=n)))
    cam = np.array(data.draw(st.lists(st.integers(0, 2), min_size=n, max_size=n)))
    uv = np.array(data.draw(st.lists(st.tuples(coords, coords), min_size=n, max_size=n)))
    keep = np.unique(np.column_stack([frame, cam, uv]), axis=0, return_index=True)[1]
    obs = Observations(('a', 'b', 'c'), frame, cam, uv, np.full(n, UNLABELLED)).take(keep)
    write_observations(tmp_path / 'r.csv', obs)
    back = read_observations(tmp_path / 'r.csv', camera_names=('a', 'b', 'c'))
    assert np.array_equal(back.frame, obs.frame) and np.array_equal(back.cam_idx, obs.cam_idx)
    assert np.array_equal(back.uv_px, obs.uv_px)  # repr() floats: bit-exact


# ------------------------------------------------------------------------------ YAML


@FUZZ
@given(edits=EDITS)
def test_calibration_yaml_mutations(small: SimSession, tmp_path: Path, edits: list[Edit]) -> None:
    write_calibration(tmp_path / 'seed', small.rig, extra={'gates': 'x'})
    seed = (tmp_path / 'seed' / 'calibration.yaml').read_bytes()
    path = tmp_path / 'calibration.yaml'
    path.write_bytes(mutate(seed, edits))
    only_our_errors(lambda: read_calibration(path))


JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**65), 2**65) | st.floats() | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=8,
)
RIG_KEYS = ['name', 'image_width', 'image_height', 'camera_matrix', 'distortion_model',
            'distortion_coefficients', 'rotation', 'translation']  # fmt: skip


@FUZZ
@given(key=st.sampled_from(RIG_KEYS), value=JSONISH, cam=st.integers(0, 3), drop=st.booleans())
def test_calibration_mapping_with_wrong_values(
    small: SimSession, key: str, value: Any, cam: int, drop: bool
) -> None:
    data = rig_to_mapping(small.rig)
    if drop:
        del data['cameras'][cam][key]
    else:
        data['cameras'][cam][key] = value
    only_our_errors(lambda: rig_from_mapping(data, source='fuzz.yaml'))


@FUZZ
@given(
    data=st.dictionaries(
        st.sampled_from([f.name for f in GateConfig.__dataclass_fields__.values()] + ['x']),
        JSONISH,
        max_size=4,
    )
)
def test_gate_config_from_any_mapping(data: dict[str, Any]) -> None:
    only_our_errors(lambda: GateConfig.from_mapping(data))


@FUZZ
@given(
    data=st.dictionaries(
        st.sampled_from(['name', 'markers_mm', 'axes', 'wand_length_mm', 'format']),
        JSONISH | st.just(THREE_AXIS_FRAME.markers_w_mm.tolist()),
        max_size=4,
    )
)
def test_static_object_from_any_mapping(data: dict[str, Any]) -> None:
    only_our_errors(lambda: StaticObject.from_mapping(data, source='f.yaml'))


# ---------------------------------------------------------------------- session file


@FUZZ
@given(edits=EDITS)
def test_session_log_mutations(small: SimSession, tmp_path: Path, edits: list[Edit]) -> None:
    seed_path = tmp_path / 'seed.log'
    log = SessionLog(seed_path, {'mode': 'full', 'cameras': list(small.rig.names)})
    for c in range(4):
        log.static(c, 0, small.static.observations.for_camera(c).uv_px[:7])
    log.wand(3, np.full((2, 4, 2), 5.0), np.ones((2, 4), dtype=bool), 250.0)
    log.wand(4, np.full((2, 4, 2), 6.0), np.ones((2, 4), dtype=bool), None, 8_333_333)
    log.close()
    path = tmp_path / 'session.log'
    path.write_bytes(mutate(seed_path.read_bytes(), edits))
    session = CalibrationSession(
        small.rig.names, ((1280, 1024),) * 4, THREE_AXIS_FRAME, SessionConfig(static_frames=1)
    )

    def resume() -> None:
        records = read_session_log(path, 4)
        session.resume(records.header, records.static, records.wand)

    only_our_errors(resume)


# ------------------------------------------------------------------------------ bags


@pytest.fixture(scope='module')
def bag_dir(small: SimSession, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mocap_calib.lab.session_bag import write_session_bag

    out = tmp_path_factory.mktemp('bag') / 'b'
    write_session_bag(out, small, rng=np.random.default_rng(1))
    return out


@pytest.fixture(scope='module')
def bag_bytes(bag_dir: Path) -> bytes:
    return next(bag_dir.glob('*.mcap')).read_bytes()


@settings(FUZZ, max_examples=40)
@given(edits=EDITS)
def test_bag_reader_mutations(bag_bytes: bytes, tmp_path: Path, edits: list[Edit]) -> None:
    from mocap_calib.io.bags.reader import bag_info
    from mocap_calib.io.bags.session import read_session_bag

    path = tmp_path / 'm.mcap'
    path.write_bytes(mutate(bag_bytes, edits))
    for read in (read_session_bag, bag_info):
        try:
            read(path)
        except MocapCalibError:
            pass


@settings(FUZZ, max_examples=40)
@given(edits=EDITS)
def test_bag_metadata_mutations(
    small: SimSession, tmp_path: Path, bag_dir: Path, edits: list[Edit]
) -> None:
    import shutil

    from mocap_calib.io.bags.session import read_session_bag

    case = tmp_path / 'case'
    shutil.rmtree(case, ignore_errors=True)
    shutil.copytree(bag_dir, case)
    meta = case / 'metadata.yaml'
    meta.write_bytes(mutate(meta.read_bytes(), edits))
    try:
        read_session_bag(case)
    except MocapCalibError:
        pass


def test_metadata_not_utf8_is_a_bag_error(bag_dir: Path, tmp_path: Path) -> None:
    import shutil

    from mocap_calib.io.bags.reader import bag_info

    shutil.copytree(bag_dir, tmp_path / 'b')
    (tmp_path / 'b' / 'metadata.yaml').write_bytes(b'\xff\xfe')
    only_our_errors(lambda: bag_info(tmp_path / 'b'))


def test_damaged_qos_profile_is_a_bag_error(bag_bytes: bytes, tmp_path: Path) -> None:
    from mocap_calib.io.bags.reader import bag_info

    marker = b'nsec: 854775807'
    assert marker in bag_bytes
    path = tmp_path / 'q.mcap'
    path.write_bytes(bag_bytes.replace(marker, b'nsec: inf775807', 1))
    only_our_errors(lambda: bag_info(path))


@pytest.mark.parametrize('value', [b'.inf', b'.nan', b'1e400', b'[1]'])
def test_damaged_qos_in_metadata_yaml_is_a_bag_error(
    bag_dir: Path, tmp_path: Path, value: bytes
) -> None:
    """The fuzz found ``lifespan: {sec: .inf}`` in metadata.yaml an OverflowError."""
    import shutil

    from mocap_calib.io.bags.session import read_session_bag

    case = tmp_path / 'b'
    shutil.copytree(bag_dir, case)
    meta = case / 'metadata.yaml'
    marker = b'sec: 9223372036'
    assert marker in meta.read_bytes()
    meta.write_bytes(meta.read_bytes().replace(marker, b'sec: ' + value, 1))
    with pytest.raises(BagError, match=r"topic '/.*': its offered QoS profile is damaged"):
        read_session_bag(case)


# -------------------------------------------------------------------------- messages

FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


class _Msg:
    """Attribute bag standing in for a rosbags / rclpy message."""

    def __init__(self, **kw: Any) -> None:
        self.__dict__.update(kw)


@FUZZ
@given(
    u=st.lists(FLOATS, max_size=5),
    v=st.lists(FLOATS, max_size=5),
    size=st.lists(FLOATS, max_size=5),
    w=st.integers(0, 5000),
    h=st.integers(0, 5000),
    name=st.sampled_from(['', 'cam0', 'cam7']),
)
def test_marker_messages_and_the_session(
    u: list[float], v: list[float], size: list[float], w: int, h: int, name: str
) -> None:
    from mocap_calib.io.messages import observation_from_msg

    stamp = _Msg(sec=1, nanosec=2)
    msg = _Msg(header=_Msg(stamp=stamp), camera_name=name, frame_index=3, u_px=u, v_px=v,
               size_px=size, intensity=[], image_width=w, image_height=h)  # fmt: skip
    session = CalibrationSession(
        ('cam0', 'cam1'), ((1280, 1024),) * 2, THREE_AXIS_FRAME, SessionConfig(static_frames=1)
    )
    session.start('full')

    def feed() -> None:
        obs = observation_from_msg(msg)
        assert np.all(np.isfinite(obs.uv_px))
        session.add_static(0, obs.frame_index, obs.uv_px)

    only_our_errors(feed)


@FUZZ
@given(
    markers=st.lists(
        st.tuples(
            st.lists(st.integers(0, 6), max_size=5),
            st.lists(FLOATS, max_size=5),
            st.lists(FLOATS, max_size=5),
            st.lists(st.booleans(), max_size=5),
            st.booleans(),
        ),
        max_size=3,
    ),
    names=st.lists(st.sampled_from(['cam0', 'cam1', 'cam2', 'camX']), max_size=4),
)
def test_matched_frames_and_the_session(markers: list[Any], names: list[str]) -> None:
    from mocap_calib.io.messages import wand_sample_from_matched

    msg = _Msg(frame_index=1, camera_names=names, markers=[
        _Msg(track_id=k, camera_indices=c, u_px=u, v_px=v, filled=f, position_valid=ok,
             position_mm=_Msg(x=1.0, y=2.0, z=math.nan))
        for k, (c, u, v, f, ok) in enumerate(markers)])  # fmt: skip
    session = CalibrationSession(
        ('cam0', 'cam1', 'cam2'), ((1280, 1024),) * 3, THREE_AXIS_FRAME, SessionConfig()
    )
    session.start('full')
    session.state = State.COLLECTING_WAND  # as after the static stage

    def feed() -> None:
        uv, mask, length = wand_sample_from_matched(msg, ('cam0', 'cam1', 'cam2'))
        session.add_wand(1, uv, mask, length)

    only_our_errors(feed)
