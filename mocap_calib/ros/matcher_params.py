"""The matcher node's parameters: ``cameras``, ``rate_hz``, ``length_gate`` and the
fields of its configs.

The fields of :class:`~mocap_calib.core.matching.config.MatcherConfig` (``wand_length_mm``
<= 0 = no length gate), of :class:`~mocap_calib.core.matching.relative.RelativeGates`
(``gates.*``, in wand lengths) and of :class:`~mocap_calib.core.matching.sync.SyncConfig`
(``sync.*``, read-only) through :class:`~mocap_calib.ros.params.ConfigParameters`, with
the descriptor ranges below.

The 3D gates are relative to the wand, as offline
(:func:`~mocap_calib.core.matching.relative.matcher_for_rig`): parameters ``gates.*``
(the fields of :class:`~mocap_calib.core.matching.relative.RelativeGates`, in wand lengths
``L`` and ``L`` per second) and ``rate_hz`` (the frame rate, for the gates that bound the
motion between frames) set ``wand_length_tol_mm``, ``duplicate_radius_mm``,
``min_depth_mm``, ``track_gate_mm`` and ``track_gate_growth_mm`` from ``wand_length_mm``
(the wand in the rig's unit; 0 = unknown: no length gate, ``L`` is the rig's own scale;
``length_gate`` false: no length gate, ``L`` still the wand);
one of those five set to another value than its default is the user's, in the rig's
unit, and kept. So a capture and rig in any unit give the same matches.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.node import Node

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.relative import REFERENCE_RATE_HZ, RelativeGates
from mocap_calib.core.matching.sync import SyncConfig
from mocap_calib.ros.node_parameters import parameters_elsewhere
from mocap_calib.ros.params import ConfigParameters, declare_node_parameter, strict_parameters

__all__ = ['MatcherParameters']

# lengths in the rig's unit (any: mm, um, m): wide ranges, the config checks them
_PX, _MM, _BIG = (0.0, 1000.0), (0.0, 1e9), 1e9
_MATCHER_BOUNDS: dict[str, tuple[float, float]] = {
    'expected_markers': (1, 64),
    'wand_length_mm': _MM,
    'wand_length_tol_mm': _MM,
    'epipolar_gate_px': _PX,
    'image_weight': (0.0, 100.0),
    'reprojection_gate_px': _PX,
    'merge_separation_px': _PX,
    'duplicate_radius_mm': _MM,
    'min_depth_mm': (0.0, _BIG),
    'max_blobs_per_camera': (1, 1000),
    'extra_candidates': (0, 100),
    'min_views_birth': (2, 64),
    'track_gate_mm': _MM,
    'track_gate_growth_mm': _MM,
    'max_gap_frames': (0, 1000),
    'fallback_gate_px': _PX,
    'track_alpha': (0.0, 1.0),
    'track_beta': (0.0, 1.0),
}
_GATE_BOUNDS: dict[str, tuple[float, float]] = {
    'length_tol': (0.0, 100.0),
    'duplicate_radius': (0.0, 100.0),
    'min_depth': (0.0, 1e6),
    'track_speed': (0.0, 1e6),
    'track_growth_speed': (0.0, 1e6),
}
_SYNC_BOUNDS: dict[str, tuple[float, float]] = {
    'tolerance_ns': (0, 10**9),
    'timeout_ns': (1, 3600 * 10**9),  # an hour: a replayed recording's (ros.live)
    'max_pending': (1, 10000),
}


class MatcherParameters:
    """Declare the matcher's parameters on ``node``.

    Args:
        node: the matcher node.
        on_change: called with the new config after an accepted change of a matcher or
            gate parameter.

    Raises:
        ConfigError: a parameter is invalid (named in the message).
    """

    def __init__(self, node: Node, on_change: Callable[[Any], None]) -> None:
        cameras = declare_node_parameter(
            node,
            'cameras',
            ['cam0', 'cam1', 'cam2', 'cam3'],
            'Cameras whose /mocap/<cam>/markers are matched (the rig may hold more or fewer).',
        )
        if not cameras or len(set(cameras)) != len(cameras):
            raise ConfigError(f'matcher: cameras must be unique and non-empty, got {cameras}')
        self.cameras = tuple(cameras)
        self.matcher = ConfigParameters(
            node,
            MatcherConfig,
            bounds=_MATCHER_BOUNDS,
            none_values={'wand_length_mm': 0.0},
            on_change=on_change,
        )
        self.gates = ConfigParameters(
            node, RelativeGates, prefix='gates.', bounds=_GATE_BOUNDS, on_change=on_change
        )
        self.rate_hz = float(
            declare_node_parameter(
                node,
                'rate_hz',
                REFERENCE_RATE_HZ,
                'frame rate of the cameras, Hz: the gates that bound the motion between two '
                'frames (gates.track_speed, gates.track_growth_speed) are divided by it',
                bounds=(0.1, 100_000.0),
            )
        )
        self.length_gate = bool(
            declare_node_parameter(
                node,
                'length_gate',
                True,
                'gate matched wands on wand_length_mm (false: wand_length_mm only scales the '
                "3D gates, as the offline pipeline's first matching)",
            )
        )
        self.sync = ConfigParameters(
            node,
            SyncConfig,
            prefix='sync.',
            fixed={'camera_names': tuple(cameras)},
            bounds=_SYNC_BOUNDS,
            read_only=['key', 'tolerance_ns', 'timeout_ns', 'max_pending'],
        )
        strict_parameters(node, parameters_elsewhere('matcher'))
