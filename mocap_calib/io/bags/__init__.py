"""rosbag2 MCAP bags: format, reader, writer and session bags (takes to observations)."""

from __future__ import annotations

from mocap_calib.io.bags import format as _format
from mocap_calib.io.bags import reader as _reader
from mocap_calib.io.bags import session as _session
from mocap_calib.io.bags import sizes as _sizes
from mocap_calib.io.bags import writer as _writer
from mocap_calib.io.bags.format import *  # noqa: F403
from mocap_calib.io.bags.reader import *  # noqa: F403
from mocap_calib.io.bags.session import *  # noqa: F403
from mocap_calib.io.bags.sizes import *  # noqa: F403
from mocap_calib.io.bags.writer import *  # noqa: F403

# the public names of every module, once each (a module may re-export another's)
__all__ = list(
    dict.fromkeys(
        [
            *_format.__all__,
            *_reader.__all__,
            *_session.__all__,
            *_sizes.__all__,
            *_writer.__all__,
        ]
    )
)
