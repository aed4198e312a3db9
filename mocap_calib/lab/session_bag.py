"""Writing a simulated session (markers and optionally rendered images) as a session bag."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from mocap_calib import __version__
from mocap_calib.core.errors import BagError
from mocap_calib.core.geometry.frames import optical_frame_id

if TYPE_CHECKING:
    from mocap_calib.lab.simulate import SimSession, SimTake
from mocap_calib.io.bags.format import (
    CAMERA_INFO_TYPE,
    IMAGE_TYPE,
    MARKERS_TYPE,
    SESSION_START_NS,
    TAKES_TOPIC,
    TAKES_TYPE,
    BagInfo,
    QosSpec,
    camera_info_topic,
    image_topic,
    markers_topic,
)
from mocap_calib.io.bags.session import TakeRecord, _stamp_ns
from mocap_calib.io.bags.writer import BagWriter
from mocap_calib.io.messages import ns_to_stamp_fields

__all__ = ['write_session_bag']

log = logging.getLogger(__name__)


# Long: the takes written in order into one open BagWriter (one block per take, sharing its
# counters); 39 lines are the docstring.
def write_session_bag(
    path: Path | str,
    session: SimSession,
    *,
    images: bool = False,
    markers: bool = True,
    rate_hz: float = 120.0,
    start_ns: int = SESSION_START_NS,
    image_noise_sigma: float = 0.0,
    image_saturated_fraction: float = 0.0,
    rng: np.random.Generator | None = None,
    compression: str = 'zstd',
    chunk_size: int = 256 * 1024,
    custom_data: Mapping[str, str] | None = None,
    msg_dir: Path | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> BagInfo:
    """Write a simulated session as one bag: static, wand, then each validation take.

    Frames are stamped at ``rate_hz`` from ``start_ns``, hardware-synchronised (all
    cameras of a frame share its stamp, log time = stamp); ``frame_index`` runs on across
    takes (static ``0..S-1``, wand ``S..``, ...). Every camera publishes every frame, with
    no blobs when it saw none. Per frame the bag holds, in this order: the take record
    (first frame of a take only), the markers of each camera, the image of each camera
    with its ``camera_info``.

    Args:
        path: bag directory to create (must not exist).
        session: from :func:`mocap_calib.lab.simulate.simulate_session`.
        images: also write ``/mocap/<cam>/image_raw`` (mono8, rendered with
            :func:`mocap_calib.lab.render.render_frame`: a disc of radius
            ``size_px / 2`` per blob, ghosts and merged blobs included) and, beside each
            image, ``/mocap/<cam>/camera_info`` as a camera driver publishes it before
            calibration (the camera_info_manager of an uncalibrated camera: size, frame
            and stamp of the image, K, D, R, P zero, no binning, no region of interest).
        markers: write ``/mocap/<cam>/markers`` (MarkerObservations: u, v, size).
        rate_hz: frame rate (stamps).
        start_ns: stamp of frame 0, ns.
        image_noise_sigma: sensor noise of the rendered images, DN (0 keeps bags small:
            noisy 1280x1024 frames compress to ~0.5 MB each).
        image_saturated_fraction: share of the rendered blobs, drawn at random, that are
            over-exposed (plateau driven past 255 and clipped, as a marker near the
            camera or a bright reflection shows); the others peak at 200 DN.
        rng: random source of the image noise and of the saturated blobs (default
            seeded 0: reproducible).
        compression: chunk compression (see :class:`BagWriter`).
        chunk_size: uncompressed bytes per chunk. Smaller than rosbag2's 1 MiB because a
            reader parses a chunk in one go (~3 us per message): 256 KiB of marker
            messages (~1500) cost ~5 ms, which a 120 Hz replay absorbs.
        custom_data: extra ``custom_data`` entries (provenance).
        msg_dir: ``mocap_calib_msgs`` ``.msg`` directory (default: found).
        progress: called per frame with the take's name, the frames written and the
            take's frames (rendering images takes a while).

    Returns:
        Summary of the written bag.

    Raises:
        BagError: ``path`` exists or cannot be written; nothing is left on failure.
    """
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise BagError(f'{path}: rate_hz must be > 0, got {rate_hz}')
    if not 0.0 <= image_saturated_fraction <= 1.0:
        raise BagError(
            f'{path}: image_saturated_fraction must be in [0, 1], got {image_saturated_fraction}'
        )
    if not (images or markers):
        raise BagError(f'{path}: nothing to write (images=False and markers=False)')
    rng = np.random.default_rng(0) if rng is None else rng
    cams = session.rig.cameras
    names = tuple(c.name for c in cams)
    takes: list[SimTake] = [session.static, session.wand, *session.validation]
    custom = {
        'mocap_calib/writer': f'mocap_calib {__version__} write_session_bag',
        'mocap_calib/takes': ', '.join(t.name for t in takes),
        **dict(custom_data or {}),
    }
    marker_qos = (QosSpec(depth=100),)
    image_qos = (QosSpec(depth=10),)
    take_qos = (QosSpec(durability='transient_local', depth=10),)
    render: Callable[..., npt.NDArray[Any]] | None = None
    if images:
        from mocap_calib.lab.render import PEAK_DN, render_frame

        render = render_frame

    with BagWriter(
        path, compression=compression, chunk_size=chunk_size, custom_data=custom, msg_dir=msg_dir
    ) as bag:
        store = bag.typestore
        Header = store.types['std_msgs/msg/Header']
        Time = store.types['builtin_interfaces/msg/Time']
        String = store.types[TAKES_TYPE]
        Markers = store.types[MARKERS_TYPE]
        Image = store.types[IMAGE_TYPE]
        CameraInfo = store.types[CAMERA_INFO_TYPE]
        Roi = store.types['sensor_msgs/msg/RegionOfInterest']
        bag.add_topic(TAKES_TOPIC, TAKES_TYPE, qos=take_qos)
        if markers:
            for name in names:
                bag.add_topic(markers_topic(name), MARKERS_TYPE, qos=marker_qos)
        if images:
            for name in names:
                bag.add_topic(image_topic(name), IMAGE_TYPE, qos=image_qos)
                bag.add_topic(camera_info_topic(name), CAMERA_INFO_TYPE, qos=image_qos)
        first = 0
        n_cams = len(cams)
        for take in takes:
            obs = take.observations
            if obs.camera_names != names:
                raise BagError(
                    f'{path}: take {take.name!r} has cameras {list(obs.camera_names)}, '
                    f'the rig {list(names)}'
                )
            n_frames = int(take.points_w_mm.shape[0])
            if len(obs) and (obs.frame.min() < 0 or obs.frame.max() >= n_frames):
                raise BagError(
                    f'{path}: take {take.name!r}: frame numbers outside 0..{n_frames - 1}'
                )
            key = obs.frame * n_cams + obs.cam_idx
            order = np.argsort(key, kind='stable')
            bounds = np.concatenate(
                [[0], np.cumsum(np.bincount(key, minlength=n_frames * n_cams))]
            )
            uv = obs.uv_px[order]
            size = np.asarray(take.size_px, dtype=np.float64)[order]
            record = TakeRecord(
                name=take.name,
                first_frame=first,
                frame_count=n_frames,
                first_stamp_ns=_stamp_ns(start_ns, first, rate_hz),
                rate_hz=float(rate_hz),
                camera_names=names,
                wand_length_mm=take.wand_length_mm,
            )
            for f in range(n_frames):
                if progress is not None:
                    progress(take.name, f, n_frames)
                frame_index = first + f
                stamp = _stamp_ns(start_ns, frame_index, rate_hz)
                sec, nsec = ns_to_stamp_fields(stamp)
                if f == 0:
                    bag.write_message(TAKES_TOPIC, stamp, String(data=record.to_yaml()))
                rows = [
                    slice(int(bounds[f * n_cams + c]), int(bounds[f * n_cams + c + 1]))
                    for c in range(n_cams)
                ]
                if markers:
                    for c, cam in enumerate(cams):
                        r = rows[c]
                        msg = Markers(
                            header=Header(
                                stamp=Time(sec=sec, nanosec=nsec),
                                frame_id=optical_frame_id(cam.name),
                            ),
                            camera_name=cam.name,
                            frame_index=frame_index,
                            u_px=np.ascontiguousarray(uv[r, 0]),
                            v_px=np.ascontiguousarray(uv[r, 1]),
                            size_px=size[r].astype(np.float32),
                            intensity=np.zeros(0, dtype=np.float32),
                            image_width=int(cam.width_px),
                            image_height=int(cam.height_px),
                        )
                        bag.write_message(markers_topic(cam.name), stamp, msg)
                if render is not None:
                    for c, cam in enumerate(cams):
                        r = rows[c]
                        peak: float | npt.NDArray[np.float64] = PEAK_DN
                        if image_saturated_fraction > 0.0:
                            over = rng.random(r.stop - r.start) < image_saturated_fraction
                            peak = np.where(over, 2.0 * 255.0, PEAK_DN)
                        img = render(
                            uv[r],
                            np.maximum(size[r] / 2.0, 0.5),
                            width=int(cam.width_px),
                            height=int(cam.height_px),
                            rng=rng,
                            noise_sigma=image_noise_sigma,
                            peak=peak,
                        )
                        msg = Image(
                            header=Header(
                                stamp=Time(sec=sec, nanosec=nsec),
                                frame_id=optical_frame_id(cam.name),
                            ),
                            height=int(cam.height_px),
                            width=int(cam.width_px),
                            encoding='mono8',
                            is_bigendian=0,
                            step=int(cam.width_px),
                            data=np.ascontiguousarray(img, dtype=np.uint8).reshape(-1),
                        )
                        bag.write_message(image_topic(cam.name), stamp, msg)
                        info_msg = CameraInfo(
                            header=msg.header,
                            height=int(cam.height_px),
                            width=int(cam.width_px),
                            distortion_model='',
                            d=np.zeros(0, dtype=np.float64),
                            k=np.zeros(9, dtype=np.float64),
                            r=np.zeros(9, dtype=np.float64),
                            p=np.zeros(12, dtype=np.float64),
                            binning_x=0,
                            binning_y=0,
                            roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
                        )
                        bag.write_message(camera_info_topic(cam.name), stamp, info_msg)
            if progress is not None:
                progress(take.name, n_frames, n_frames)
            first += n_frames
        info = bag.close()
    log.info('%s: %d messages, %d takes', path, info.message_count, len(takes))
    return info
