"""The calibrator node's parameters: its own (read at start-up) and its configs' fields.

The node's own parameters (cameras, image size, files, rates) are read-only: the node
is built on them. ``static_frames``, ``wand_frames_target``, ``wand_frame_stride``
(:class:`~mocap_calib.core.session.SessionConfig`), ``method``, ``wand_length_mm``
(:class:`~mocap_calib.core.pipeline.PipelineConfig`), ``gates.*``
(:class:`~mocap_calib.core.gates.GateConfig`) and ``refine.*``
(:class:`~mocap_calib.core.refine.optimize.RefineConfig`; its ``distortion_prior_sd``
mapping as one float per coefficient, ``refine.distortion_prior_sd.k2``, negative = no
prior on it) are the fields of those
configs through :class:`~mocap_calib.ros.params.ConfigParameters`: their defaults are the
offline pipeline's, a change is validated by the config and applies from the next
calibration.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path

from rclpy.node import Node

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.pipeline import PipelineConfig
from mocap_calib.core.refine.config import DISTORTION_COEFFICIENTS
from mocap_calib.core.refine.optimize import RefineConfig
from mocap_calib.core.rematch import RematchConfig
from mocap_calib.core.session import MODES, SessionConfig
from mocap_calib.core.stall import STALL_S
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.io.atomic import check_writable, path_inside
from mocap_calib.io.store import check_camera_names
from mocap_calib.io.yamlfiles import load_static_object
from mocap_calib.ros.node_parameters import parameters_elsewhere
from mocap_calib.ros.params import ConfigParameters, declare_node_parameter, strict_parameters

__all__ = ['NodeSettings', 'CalibratorParameters', 'CAMERA_INFO_TOPIC']

CAMERA_INFO_TOPIC = '/mocap/calibration/{camera}/camera_info'
"""Where the calibrated CameraInfo goes (``camera_info_topic``): beside the driver's
``/mocap/<cam>/camera_info`` a second publisher on that topic would interleave two
calibrations; a driver takes ours from its ``camera_info_url`` (``<output_dir>/<cam>.yaml``)."""

_SESSION_BOUNDS = {
    'static_frames': (1, 100_000),
    'wand_frames_target': (20, 1_000_000),
    'wand_frame_stride': (1, 10_000),
}
_GATE_BOUNDS = {  # the gates a live calibration is judged by (no validation takes live)
    'min_coverage': (0.0, 1.0), 'min_image_coverage': (0.0, 1.0),
    'min_samples_per_camera': (0, 10_000_000), 'max_wand_sd_mm': (1e-3, 1e3),
    'max_wand_sd_ratio': (1e-3, 1e3), 'max_wand_max_mm': (1e-3, 1e4),
    'max_percentile': (50.0, 100.0), 'max_reprojection_rms_px': (1e-3, 1e3),
    'max_wand_bias_mm': (1e-3, 1e3), 'max_static_reprojection_px': (1e-3, 1e3),
    'max_wand_scale_error': (1e-4, 1.0), 'max_frame_scale_error': (1e-6, 1.0),
    'max_outlier_share': (0.0, 1.0), 'max_camera_motion_d2': (1e-3, 1e9),
    'max_frame_offset_px': (1e-3, 1e4),
}  # fmt: skip
_REFINE_BOUNDS = {
    'ridge': (0.0, 1e6), 'outlier_factor': (1.0, 1e3), 'frame_tolerance_mm': (0.0, 10.0),
}  # fmt: skip
_REMATCH_BOUNDS = {
    'max_passes': (1, 20), 'factor': (1e-3, 1e3), 'min_reprojection_gate_px': (1e-3, 1e3),
    'min_length_gate_mm': (1e-6, 1e6), 'first_length_gate': (1e-6, 1.0),
    'first_gate_px': (0.0, 1e4), 'static_share': (0.0, 1.0), 'static_radius_px': (1e-3, 1e3),
    'min_kept': (0.0, 1.0), 'frame_pair_radius': (1e-6, 10.0),
}  # fmt: skip
_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*')


@dataclass(frozen=True, slots=True)
class NodeSettings:
    """The calibrator's own parameters, checked.

    Attributes:
        cameras: camera names, rig order (topic tokens and file names).
        image_size_px: (width, height) of every camera.
        frame: the static object (``frame_file``, or the paper's three-axis frame).
        output_dir: the calibration store's directory (created, writable).
        session_file: the session file, inside ``output_dir``.
        world_frame: frame_id of ``/tf_static`` and ``/mocap/rig``.
        camera_info_topics: the calibrated CameraInfo's topic per camera, rig order.
        mode: the mode of a ``~/calibrate`` request that gives none.
        status_rate_hz: status publication rate.
        collect_timeout_s: end the wand collection this long after it began (0 = never).
        stall_s: a wand collection without a frame this long is reported stalled.
        resume: resume the session file at start-up.
    """

    cameras: tuple[str, ...]
    image_size_px: tuple[int, int]
    frame: StaticObject
    output_dir: Path
    session_file: Path
    world_frame: str
    camera_info_topics: tuple[str, ...]
    mode: str
    status_rate_hz: float
    collect_timeout_s: float
    stall_s: float
    resume: bool


class CalibratorParameters:
    """Declare every parameter of the calibrator on ``node``.

    Args:
        node: the calibrator node.
        on_change: called after an accepted change of a config's parameter.

    Raises:
        ConfigError: a parameter is invalid (its name in the message).
    """

    def __init__(self, node: Node, on_change: Callable[[], None]) -> None:
        p = functools.partial(declare_node_parameter, node)
        cams = list(p('cameras', ['cam0', 'cam1', 'cam2', 'cam3'], 'camera names, rig order'))
        size = (
            p('image_width', 1280, 'image width of every camera, px', bounds=(1, 100_000)),
            p('image_height', 1024, 'image height of every camera, px', bounds=(1, 100_000)),
        )
        frame_file = p('frame_file', '', "static object YAML ('' = paper frame)")
        out_dir = Path(p('output_dir', 'calibration', 'results folder; a relative path '
                         "resolves against the node's working directory"))  # fmt: skip
        world = p('world_frame', 'mocap_world', 'frame_id of /tf_static and /mocap/rig')
        info_topic = p('camera_info_topic', CAMERA_INFO_TOPIC, "the calibrated CameraInfo per "
                       "camera, '{camera}' = its name; not the camera driver's "
                       '/mocap/<cam>/camera_info')  # fmt: skip
        mode = p(
            'mode',
            'full',
            "mode of a ~/calibrate request that gives none ('' mode): "
            'full, refine, static-only, or wand-only (no static frame: the rig from the '
            "wand alone, world = the first camera's optical frame; wand_length_mm needed "
            "unless the frame's wand is used)",
            constraints='one of: ' + ', '.join(MODES),
        )
        if mode not in MODES:
            raise ConfigError(f'parameter mode: {mode!r} is not one of {list(MODES)}')
        rate = p('status_rate_hz', 2.0, 'status publication rate', bounds=(0.5, 50.0))
        timeout_s = p('collect_timeout_s', 0.0, 'end the wand collection this long after it '
                      'started and optimise what it has, if the gates on the samples allow it, '
                      'else fail naming what was short, s (0 = wait for the target)',
                      bounds=(0.0, 1e6))  # fmt: skip
        stall_s = p('stall_s', STALL_S, 'the status reports a stalled wand collection after '
                    'this long without a wand frame, s', bounds=(0.1, 3600.0))  # fmt: skip
        log_name = p('session_file', '', "'' = <output_dir>/session.log")
        resume = p('resume', False, 'resume the session file')
        bad = [c for c in cams if not _NAME.fullmatch(c)]
        if bad or not cams or len(set(cams)) != len(cams):
            raise ConfigError(
                f'parameter cameras: {cams} must be unique names of letters, digits and _ '
                f'starting with a letter (refused: {bad or "repeats or empty"})'
            )
        check_camera_names(cams, 'parameter cameras')
        if '{camera}' not in info_topic:
            raise ConfigError(
                f"calibrator: camera_info_topic {info_topic!r} must contain '{{camera}}' (one "
                'topic per camera)'
            )
        check_writable(out_dir, 'parameter output_dir')
        log_path = path_inside(out_dir, log_name or 'session.log', 'parameter session_file')
        changed = lambda _: on_change()  # noqa: E731
        nxt = 'from the next calibration (at once when none is under way)'
        self._configs = (
            ConfigParameters(node, SessionConfig, only=list(_SESSION_BOUNDS),
                             bounds=_SESSION_BOUNDS, on_change=changed, applies=nxt),
            ConfigParameters(node, PipelineConfig, only=['method', 'wand_length_mm'],
                             bounds={'wand_length_mm': (0.0, 10_000.0)},
                             none_values={'wand_length_mm': 0.0}, on_change=changed,
                             applies=nxt),
            # gates.unit: the capture's length unit, the gates.*_mm limits converted into it
            ConfigParameters(node, GateConfig, prefix='gates.', only=[*_GATE_BOUNDS, 'unit'],
                             bounds=_GATE_BOUNDS, on_change=changed, applies=nxt),
            # refine.distortion_prior_sd.<k1|k2|p1|p2|k3>: the final step's prior, sd per
            # coefficient (negative = none; the YAML's {k2: 0.1} is k2 0.1, the rest -1)
            ConfigParameters(node, RefineConfig, prefix='refine.', bounds=_REFINE_BOUNDS,
                             only=['ridge', 'polish', 'outlier_factor', 'distortion_prior_sd',
                                   'frame_tolerance_mm'],
                             per_key={'distortion_prior_sd': DISTORTION_COEFFICIENTS},
                             on_change=changed, applies=nxt),
            # match, refine, re-match (core/rematch.py): read at start-up
            ConfigParameters(node, RematchConfig, prefix='rematch.', bounds=_REMATCH_BOUNDS,
                             read_only=[f.name for f in fields(RematchConfig)]),
        )  # fmt: skip
        strict_parameters(node, parameters_elsewhere('calibrator'))
        frame = load_static_object(Path(frame_file)) if frame_file else THREE_AXIS_FRAME
        self.settings = NodeSettings(
            tuple(cams), (int(size[0]), int(size[1])), frame, out_dir, log_path, world,
            tuple(info_topic.replace('{camera}', c) for c in cams), mode, float(rate),
            float(timeout_s), float(stall_s), bool(resume),
        )  # fmt: skip

    def session_config(self) -> SessionConfig:
        """The session settings the parameters give now (each part validated by its config)."""
        session, pipeline, gates, refine, rematch = (c.config for c in self._configs)
        return replace(  # type: ignore[arg-type]
            session,
            pipeline=replace(pipeline, gates=gates, refine=refine, rematch=rematch),  # type: ignore[arg-type]
        )
