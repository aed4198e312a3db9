"""Image sizes recorded in a bag (io.bag_sizes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.errors import BagError
from mocap_calib.io.bags.sizes import CAMERA_INFO_TYPE, recording_image_sizes
from mocap_calib.io.bags.writer import BagWriter

BAGS = Path(__file__).resolve().parents[2] / 'bags'


def _camera_info(store, w: int, h: int):  # type: ignore[no-untyped-def]
    T = store.types
    header = T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=1, nanosec=0), frame_id='cam'
    )
    roi = T['sensor_msgs/msg/RegionOfInterest'](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return T[CAMERA_INFO_TYPE](
        header=header,
        height=h,
        width=w,
        distortion_model='plumb_bob',
        d=np.zeros(5),
        k=np.eye(3).ravel(),
        r=np.eye(3).ravel(),
        p=np.zeros(12),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def test_camera_info_and_images_give_the_sizes(tmp_path: Path) -> None:
    assert recording_image_sizes(BAGS / 'paper4_images') == {
        f'cam{i}': (1280, 1024) for i in range(4)
    }
    assert recording_image_sizes(BAGS / 'paper4_session') == {}  # markers only
    out = tmp_path / 'infos'
    with BagWriter(out) as bag:
        for name, (w, h) in (('cam0', (1280, 800)), ('cam1', (640, 480))):
            bag.add_topic(f'/mocap/{name}/camera_info', CAMERA_INFO_TYPE)
            for t in range(3):
                bag.write_message(
                    f'/mocap/{name}/camera_info', 10 + t, _camera_info(bag.typestore, w, h)
                )
    assert recording_image_sizes(out) == {'cam0': (1280, 800), 'cam1': (640, 480)}


def test_an_unreadable_bag_is_refused(tmp_path: Path) -> None:
    with pytest.raises(BagError):
        recording_image_sizes(tmp_path / 'none')
