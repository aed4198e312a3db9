"""The parameter names of each node of the graph, known without starting one.

``mocap-calib live`` checks a parameters file against them before it starts anything
(:func:`~mocap_calib.ros.live.check_params_file`), and each node's
:func:`~mocap_calib.ros.params.strict_parameters` lets a key that another node declares
pass (a ``/**`` section feeds every node every key). The parts a node declares from all
the fields of a core config are derived from the config; the rest are listed here.
``test/ros/test_strict_params.py`` starts every node and checks that it declares exactly
these names: a node that gains or loses a parameter updates this table.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import fields
from types import MappingProxyType

from mocap_calib.core.detection.config import DetectorConfig
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.relative import RelativeGates
from mocap_calib.core.matching.sync import SyncConfig
from mocap_calib.core.refine.config import DISTORTION_COEFFICIENTS
from mocap_calib.core.rematch import RematchConfig

__all__ = ['NODE_PARAMETERS', 'ROS_PARAMETERS', 'graph_parameters', 'parameters_elsewhere']

#: Parameters rclpy itself declares or reads on every node (never refused as unknown).
ROS_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})


def _fields(cls: type, prefix: str = '', skip: Iterable[str] = ()) -> frozenset[str]:
    skipped = set(skip)
    return frozenset(prefix + f.name for f in fields(cls) if f.name not in skipped)  # type: ignore[arg-type]


_CALIBRATOR_GATES = (
    'max_camera_motion_d2',
    'max_frame_offset_px',
    'max_frame_scale_error',
    'max_outlier_share',
    'max_percentile',
    'max_reprojection_rms_px',
    'max_static_reprojection_px',
    'max_wand_bias_mm',
    'max_wand_max_mm',
    'max_wand_scale_error',
    'max_wand_sd_mm',
    'max_wand_sd_ratio',
    'min_coverage',
    'min_image_coverage',
    'min_samples_per_camera',
    'unit',
)

#: Node name -> the parameters it declares (rclpy's own, :data:`ROS_PARAMETERS`, left out).
NODE_PARAMETERS: Mapping[str, frozenset[str]] = MappingProxyType(
    {
        'calibrator': frozenset(
            {
                'cameras',
                'camera_info_topic',
                'collect_timeout_s',
                'frame_file',
                'image_height',
                'image_width',
                'method',
                'mode',
                'output_dir',
                'resume',
                'session_file',
                'stall_s',
                'static_frames',
                'status_rate_hz',
                'wand_frame_stride',
                'wand_frames_target',
                'wand_length_mm',
                'world_frame',
                'refine.frame_tolerance_mm',
                'refine.outlier_factor',
                'refine.polish',
                'refine.ridge',
                *(f'refine.distortion_prior_sd.{k}' for k in DISTORTION_COEFFICIENTS),
                *(f'gates.{g}' for g in _CALIBRATOR_GATES),
            }
        )
        | _fields(RematchConfig, 'rematch.'),
        'matcher': frozenset({'cameras', 'rate_hz', 'length_gate'})
        | _fields(MatcherConfig)
        | _fields(RelativeGates, 'gates.')
        | _fields(SyncConfig, 'sync.', skip=('camera_names',)),
        'detector': frozenset(
            {'cameras', 'image_topics', 'reflection_mask_frames', 'image_reliable'}
        )
        | _fields(DetectorConfig),
        'visualizer': frozenset(
            {
                'cameras',
                'diagnostics_rate_hz',
                'frame_file',
                'frustum_depth_mm',
                'marker_rate_hz',
                'max_residual_px',
                'stale_after_s',
                'unit',
                'volume_cell_mm',
                'wand_length_mm',
                'wand_length_tol_mm',
                'window_frames',
            }
        ),
    }
)


def graph_parameters() -> frozenset[str]:
    """Every parameter name some node of the graph declares."""
    return frozenset().union(*NODE_PARAMETERS.values())


def parameters_elsewhere(node: str) -> frozenset[str]:
    """The parameters of the graph's nodes other than ``node``."""
    return frozenset().union(*(v for k, v in NODE_PARAMETERS.items() if k != node))
