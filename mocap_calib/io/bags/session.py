"""Session bags: take records and reading the takes of a bag into observations."""

from __future__ import annotations

import fnmatch
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt
import yaml

from mocap_calib.core.errors import BagError, MocapCalibError
from mocap_calib.core.observations import UNLABELLED, Observations

if TYPE_CHECKING:
    pass
from mocap_calib.core.errors import ObservationError
from mocap_calib.io.bags.format import (
    CAMERA_INFO_TYPE,
    TAKE_FORMAT,
    TAKES_TOPIC,
    image_topic,
    markers_topic,
)
from mocap_calib.io.bags.reader import BagReader
from mocap_calib.io.bags.sizes import first_sensor_geometries

# The one reader module: it reads rosbags objects by attribute.
from mocap_calib.io.messages import (
    camera_info_topic_of,
    camera_of_topic,
    check_image_geometry,
    image_from_msg,
    observation_from_msg,
    sensor_geometry_from_camera_info,
    stamp_to_ns,
)

__all__ = [
    'TakeRecord',
    'take_records',
    'ImageDetector',
    'read_session_bag',
    'ValidationTake',
    'take_wand_length_mm',
    'validation_takes',
]


# --------------------------------------------------------------------------- sessions


@dataclass(frozen=True, slots=True)
class TakeRecord:
    """Where a take is in a session bag; one per take on ``/mocap/session/takes``.

    Published as ``std_msgs/msg/String`` whose ``data`` is YAML (format
    ``mocap_calib/take/1``), once, at the stamp of the take's first frame::

        format: mocap_calib/take/1
        take: wand
        first_frame: 30          # frame_index of the take's first frame
        frame_count: 1000        # frames first_frame .. first_frame + frame_count - 1
        first_stamp_ns: 1720000000250000000
        rate_hz: 120.0
        camera_names: [cam0, cam1, cam2, cam3]   # rig order
        wand_length_mm: 250.03   # null for the static take

    Attributes:
        name: take name (``static``, ``wand``, ``val390``, ...).
        first_frame: rig ``frame_index`` of its first frame.
        frame_count: number of frames.
        first_stamp_ns: header stamp of its first frame, ns.
        rate_hz: frame rate.
        camera_names: cameras in rig order.
        wand_length_mm: nominal wand length, or None (static frame).
    """

    name: str
    first_frame: int
    frame_count: int
    first_stamp_ns: int
    rate_hz: float
    camera_names: tuple[str, ...]
    wand_length_mm: float | None = None

    def to_yaml(self) -> str:
        """The YAML text published in ``std_msgs/String.data``."""
        return yaml.safe_dump(
            {
                'format': TAKE_FORMAT,
                'take': self.name,
                'first_frame': int(self.first_frame),
                'frame_count': int(self.frame_count),
                'first_stamp_ns': int(self.first_stamp_ns),
                'rate_hz': float(self.rate_hz),
                'camera_names': list(self.camera_names),
                'wand_length_mm': (
                    None if self.wand_length_mm is None else float(self.wand_length_mm)
                ),
            },
            sort_keys=False,
            default_flow_style=None,
        )

    @classmethod
    def from_yaml(cls, text: str, *, source: str) -> TakeRecord:
        """Parse a take record; BagError naming ``source`` when malformed."""
        try:
            d = yaml.safe_load(text)
            if not isinstance(d, dict) or d.get('format') != TAKE_FORMAT:
                raise ValueError(f'expected a mapping with format: {TAKE_FORMAT}')
            wand = d.get('wand_length_mm')
            return cls(
                name=str(d['take']),
                first_frame=int(d['first_frame']),
                frame_count=int(d['frame_count']),
                first_stamp_ns=int(d['first_stamp_ns']),
                rate_hz=float(d['rate_hz']),
                camera_names=tuple(str(c) for c in d['camera_names']),
                wand_length_mm=None if wand is None else float(wand),
            )
        except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
            raise BagError(f'{source}: malformed take record: {err}') from err

    def contains(self, frame_index: int) -> bool:
        """True when ``frame_index`` is one of the take's frames."""
        return self.first_frame <= frame_index < self.first_frame + self.frame_count


ImageDetector = Callable[[npt.NDArray[Any], str], npt.ArrayLike]
"""Hook of :func:`read_session_bag` for image-only bags: ``(image, camera) -> uv_px``.

``image`` is ``(H, W)`` uint8 (mono8) or uint16 (mono16); the result is ``(N, 2)``
blob centres, px, OpenCV convention. E.g.
``lambda img, cam: detect_markers(img, config).uv_px`` with
:mod:`mocap_calib.core.detection.detector`.
"""


def _stamp_ns(start_ns: int, frame_index: int, rate_hz: float) -> int:
    return start_ns + int(round(frame_index * 1e9 / rate_hz))


def take_records(bag: BagReader) -> list[tuple[int, TakeRecord]]:
    """(log time ns, record) of every ``/mocap/session/takes`` message, in bag order.

    Empty for a bag without the topic (a plain live recording).

    Raises:
        BagError: a record is not a take record (the message names the bag and topic).
    """
    if TAKES_TOPIC not in {t.name for t in bag.info.topics}:
        return []
    return [
        (m.log_time_ns, TakeRecord.from_yaml(m.message.data, source=f'{bag.path}: {m.topic}'))
        for m in bag.messages([TAKES_TOPIC])
    ]


# Long: one pass over the bag (takes, observations, images) with a message naming topic and stamp;
# 25 lines are the docstring.
def read_session_bag(
    path: Path | str,
    *,
    source: Literal['auto', 'markers', 'images'] = 'auto',
    detector: ImageDetector | None = None,
    msg_dir: Path | None = None,
) -> dict[str, Observations]:
    """Read a session bag back into one :class:`Observations` table per take.

    Takes come from the ``/mocap/session/takes`` records (see :class:`TakeRecord`); a
    bag without them (a plain live recording) is one take called ``recording``. Frame
    numbers are take-local (``frame_index - first_frame``, so ``0..F-1`` as in the
    simulator); rows are ordered by (frame, camera) with each camera's blob order kept;
    labels are ``UNLABELLED``. Cameras are in the take records' rig order, else in the
    order the bag's marker topics were declared.

    Args:
        path: bag directory or ``.mcap`` file.
        source: ``'markers'`` reads ``/mocap/<cam>/markers``; ``'images'`` runs
            ``detector`` on ``/mocap/<cam>/image_raw`` (frames matched by stamp: the
            take record's first stamp and rate, else one frame per distinct stamp; with
            the driver's ``/mocap/<cam>/camera_info`` beside them, in sensor pixels:
            binning and region of interest undone, an image of another size refused);
            ``'auto'`` takes markers when the bag has them, else images.
        detector: the image hook (see :data:`ImageDetector`), required for images.
        msg_dir: ``mocap_calib_msgs`` ``.msg`` directory (default: found).

    Returns:
        ``{take name: Observations}`` in take order.

    Raises:
        BagError: unreadable bag (see :class:`BagReader`), no marker or image topics, an
            image bag without ``detector``, a camera or frame outside the take records.
    """
    path = Path(path)
    with BagReader(path, msg_dir=msg_dir) as bag:
        names = [t.name for t in bag.info.topics]
        marker_topics = [n for n in names if fnmatch.fnmatchcase(n, markers_topic('*'))]
        image_topics = [n for n in names if fnmatch.fnmatchcase(n, image_topic('*'))]
        if source == 'auto':
            source = 'markers' if marker_topics else 'images'
        wanted = marker_topics if source == 'markers' else image_topics
        if not wanted:
            kind = markers_topic('<cam>') if source == 'markers' else image_topic('<cam>')
            raise BagError(f'{path}: no {kind} topics in the bag (topics: {names})')
        detect = detector if detector is not None else _no_detector
        if source == 'images' and detector is None:
            raise BagError(
                f'{path}: the bag has images only ({len(image_topics)} image topics); pass '
                'detector=... (an ImageDetector, e.g. from mocap_calib.core.detection.detector) '
                'to read it'
            )
        records = [r for _, r in take_records(bag)]
        if records:
            camera_names = list(records[0].camera_names)
            for r in records[1:]:
                if list(r.camera_names) != camera_names:
                    raise BagError(
                        f'{path}: {TAKES_TOPIC}: take {r.name!r} lists cameras '
                        f'{list(r.camera_names)}, the first take {camera_names}'
                    )
        else:
            camera_names = [camera_of_topic(t) for t in wanted]
        cam_index = {c: i for i, c in enumerate(camera_names)}
        n_takes = max(len(records), 1)
        frames: list[list[int]] = [[] for _ in range(n_takes)]
        cams: list[list[int]] = [[] for _ in range(n_takes)]
        uvs: list[list[npt.NDArray[np.float64]]] = [[] for _ in range(n_takes)]
        sizes: list[list[npt.NDArray[np.float64]]] = [[] for _ in range(n_takes)]
        stamp_frames: dict[int, int] = {}

        def take_of(frame_index: int, where: str) -> tuple[int, int]:
            if not records:
                return 0, frame_index
            for k, r in enumerate(records):
                if r.contains(frame_index):
                    return k, frame_index - r.first_frame
            raise BagError(f'{where}: frame_index {frame_index} is in no take of {TAKES_TOPIC}')

        infos: dict[str, str] = {}
        if source == 'images':
            have = {t.name for t in bag.info.topics if t.msgtype == CAMERA_INFO_TYPE}
            infos = {
                camera_info_topic_of(t): camera_of_topic(t)
                for t in wanted
                if camera_info_topic_of(t) in have
            }
        geometry = first_sensor_geometries(path, infos)
        for m in bag.messages([*wanted, *infos]):
            where = f'{path}: topic {m.topic!r}'
            msg = m.message
            if m.topic in infos:
                at = f'{where} at stamp {stamp_to_ns(msg.header.stamp)} ns'
                geometry[infos[m.topic]] = sensor_geometry_from_camera_info(msg, where=at)
                continue
            try:
                if source == 'markers':
                    fo = observation_from_msg(msg, topic=m.topic)
                    cam, frame_index, uv = fo.camera_name, fo.frame_index, fo.uv_px
                    size = np.asarray(fo.size_px, dtype=np.float64)
                else:
                    cam = camera_of_topic(m.topic)
                    stamp = stamp_to_ns(msg.header.stamp)
                    frame_index = _frame_from_stamp(stamp, records, stamp_frames, where)
                    geo = geometry.get(cam)
                    if geo is not None:
                        at = f'topic {m.topic!r} at stamp {stamp} ns'
                        check_image_geometry(geo, int(msg.width), int(msg.height), where=at)
                    image = image_from_msg(msg)
                    try:
                        uv = np.asarray(detect(image, cam), dtype=np.float64).reshape(-1, 2)
                    except MocapCalibError:
                        raise
                    except Exception as err:  # the hook is user code
                        raise BagError(
                            f'{where}: detector failed on frame {frame_index}: {err}'
                        ) from err
                    if geo is not None:
                        uv = geo.to_sensor_px(uv)
                    size = np.full(uv.shape[0], np.nan)
            except ObservationError as err:
                raise BagError(f'{path}: {err}') from err
            if cam not in cam_index:
                raise BagError(f'{where}: camera {cam!r} is not one of {camera_names}')
            k, local = take_of(frame_index, where)
            frames[k].append(local)
            cams[k].append(cam_index[cam])
            uvs[k].append(uv)
            sizes[k].append(size)

    out: dict[str, Observations] = {}
    take_names = [r.name for r in records] if records else ['recording']
    for k, name in enumerate(take_names):
        counts = np.array([u.shape[0] for u in uvs[k]], dtype=np.int64)
        if counts.sum() == 0:
            out[name] = Observations.empty(camera_names)
            continue
        frame = np.repeat(np.array(frames[k], dtype=np.int64), counts)
        cam_col = np.repeat(np.array(cams[k], dtype=np.int64), counts)
        uv_all = np.concatenate(uvs[k])
        order = np.lexsort((cam_col, frame))  # stable: each camera's blob order is kept
        size_all = np.concatenate(sizes[k])
        obs = Observations(
            tuple(camera_names),
            frame[order],
            cam_col[order],
            uv_all[order],
            np.full(frame.size, UNLABELLED, dtype=np.int64),
            size_all[order] if np.any(np.isfinite(size_all)) else None,  # blob diameters
        )
        out[name] = obs
    return out


def _no_detector(image: npt.NDArray[Any], camera: str) -> npt.ArrayLike:
    raise BagError(f'camera {camera!r}: no image detector given')


def _frame_from_stamp(
    stamp: int, records: Sequence[TakeRecord], seen: dict[int, int], where: str
) -> int:
    """Rig frame index of an image stamp (take records' rate, else distinct stamps)."""
    for r in records:
        offset = (stamp - r.first_stamp_ns) * r.rate_hz / 1e9
        local = int(round(offset))
        if 0 <= local < r.frame_count and abs(offset - local) < 0.25:
            return r.first_frame + local
    if records:
        raise BagError(f'{where}: image stamp {stamp} ns falls in no take of {TAKES_TOPIC}')
    if stamp not in seen:
        seen[stamp] = len(seen)
    return seen[stamp]


@dataclass(frozen=True, slots=True)
class ValidationTake:
    """A validation take of a session bag (a take whose name starts with ``val``).

    Attributes:
        name: take name, e.g. ``val390``.
        observations: its blobs, as :func:`read_session_bag` returns them.
        wand_length_mm: the validation wand's length (see :func:`take_wand_length_mm`),
            None when neither the take record nor the name gives it.
        frame_count: frames of the take from its take record (None without a record).
    """

    name: str
    observations: Observations
    wand_length_mm: float | None
    frame_count: int | None


def take_wand_length_mm(name: str, record: TakeRecord | None) -> float | None:
    """The wand length of a validation take, mm: its take record's, else its name's number.

    ``val390`` without a record -> 390.0; a record's ``wand_length_mm`` wins over the
    name; None when neither gives one.
    """
    if record is not None and record.wand_length_mm is not None:
        return float(record.wand_length_mm)
    digits = name[3:] if name.startswith('val') else ''
    if digits.replace('.', '', 1).isdigit():
        return float(digits)
    return None


def validation_takes(path: Path | str, takes: Mapping[str, Observations]) -> list[ValidationTake]:
    """The ``val...`` takes of a session bag with their wand lengths and frame counts.

    Args:
        path: the bag (for its take records on ``/mocap/session/takes``).
        takes: its takes, from :func:`read_session_bag`.

    Raises:
        BagError: the bag cannot be read or a take record is malformed.
    """
    with BagReader(path) as bag:
        records = {r.name: r for _, r in take_records(bag)}
    out = []
    for name, obs in takes.items():
        if not name.startswith('val'):
            continue
        rec = records.get(name)
        out.append(
            ValidationTake(
                name=name,
                observations=obs,
                wand_length_mm=take_wand_length_mm(name, rec),
                frame_count=rec.frame_count if rec is not None else None,
            )
        )
    return out
