"""Options of the commands that read observation CSVs: layout, image sizes, matcher gates.

``calibrate``, ``match`` and ``validate`` read long-form CSVs of other tools
(``--columns``, ``--where``, ``--origin``: :mod:`mocap_calib.io.csv_layout`) and take the
matcher's 3D gates in wand lengths (``--gates``, ``--rate``:
:mod:`mocap_calib.core.matching.relative`); ``calibrate`` also takes per-camera image
sizes (``--cameras``, ``--image-size``: :mod:`mocap_calib.core.image_size`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mocap_calib.core.errors import ConfigError

__all__ = [
    'add_csv_options',
    'add_size_options',
    'add_gate_options',
    'csv_layout',
    'relative_gates',
    'read_csv_takes',
    'resolve_sizes',
    'defer_warning',
    'print_warnings',
]


def add_csv_options(p: argparse.ArgumentParser) -> None:
    """``--columns``, ``--where``, ``--origin`` (the observation CSVs' layout)."""
    p.add_argument(
        '--columns',
        metavar='OURS=THEIRS,...',
        help="another tool's column names, e.g. frame=Frame,camera=Camera,u=X,v=Y[,label=L]"
        '[,size=D] (size: blob diameter, px: tells the ends of a wand whose balls differ)',
    )
    p.add_argument(
        '--where',
        action='append',
        default=[],
        metavar='COLUMN=VALUE',
        help='keep only rows with COLUMN equal to VALUE (COLUMN!=VALUE: drop them); '
        'repeatable, all must hold',
    )
    p.add_argument(
        '--origin',
        choices=('opencv', 'matlab'),
        default='opencv',
        help="the CSVs' pixel origin: opencv (top-left pixel centre 0,0; default) or matlab (1,1)",
    )
    from mocap_calib.cli.common import _csv_limit_args

    _csv_limit_args(p)  # --max-blobs, --max-frames, --max-blobs-per-frame, --max-cameras


def add_size_options(p: argparse.ArgumentParser) -> None:
    """``--cameras`` and ``--image-size`` (per-camera image sizes)."""
    p.add_argument(
        '--cameras',
        type=Path,
        metavar='YAML',
        help='camera names and image sizes: cameras: [{name, width, height}, ...] '
        '(or a calibration.yaml)',
    )
    p.add_argument(
        '--image-size',
        metavar='[CAM=]WxH,...',
        help='WIDTHxHEIGHT of every camera, or CAM=WxH per camera (default: --cameras, the '
        "bag's CameraInfo, else inferred from the blobs with a warning)",
    )


def add_gate_options(p: argparse.ArgumentParser) -> None:
    """``--gates`` and ``--rate`` (the matcher's 3D gates in wand lengths)."""
    p.add_argument(
        '--gates',
        metavar='NAME=VALUE,...',
        help='matcher gates in wand lengths L: length_tol (0.32), duplicate_radius (0.12), '
        'min_depth (0.4), track_speed (48 L/s), track_growth_speed (4.8 L/s)',
    )
    p.add_argument(
        '--rate', type=float, metavar='HZ', help='frame rate of the capture, Hz (default 120)'
    )


def add_rematch_option(p: argparse.ArgumentParser) -> None:
    """``--rematch``: the settings of match, refine, re-match."""
    p.add_argument(
        '--rematch',
        metavar='NAME=VALUE,...',
        help="match, refine, re-match: max_passes (3), first_gate_px (0 = the matcher's "
        '20 px), first_length_gate (0.2 of the wand), factor (6), min_reprojection_gate_px '
        '(1.5), min_length_gate_mm (0.5), static_share (0.3), static_radius_px (1), '
        'min_kept (0.8), frame_pair_radius (0.1 of the wand); see the README, Quality gates',
    )


def rematch_config(args: argparse.Namespace) -> Any:
    """The :class:`~mocap_calib.core.rematch.RematchConfig` of ``--rematch``."""
    from mocap_calib.core.rematch import RematchConfig

    text = getattr(args, 'rematch', None)
    if not text:
        return RematchConfig()
    items: dict[str, object] = {}
    for item in text.split(','):
        name, sep, value = item.partition('=')
        if not sep or not name.strip():
            raise ConfigError(f'--rematch: expected NAME=VALUE, got {item!r}')
        items[name.strip()] = value.strip()
    try:
        return RematchConfig.from_mapping(items)
    except ConfigError as err:
        raise ConfigError(f'--rematch: {err}') from None


def add_unit_option(p: argparse.ArgumentParser) -> None:
    """``--unit``: the capture's length unit (of the wand length, frame and rig)."""
    from mocap_calib.core.gates import LENGTH_UNITS_MM

    p.add_argument(
        '--unit',
        choices=list(LENGTH_UNITS_MM),
        default='mm',
        help="the capture's length unit (wand length, frame markers, rig; default mm): "
        'the quality gates given in mm (max_wand_sd_mm, max_wand_max_mm, max_wand_bias_mm) '
        'are converted into it and the lengths printed are labelled with it',
    )


def unit_of(args: argparse.Namespace) -> str:
    """``--unit`` (mm when the command has none)."""
    return str(getattr(args, 'unit', None) or 'mm')


def gate_config(args: argparse.Namespace) -> Any:
    """The quality :class:`~mocap_calib.core.gates.GateConfig` of the options (``--unit``)."""
    from mocap_calib.core.gates import GateConfig

    return GateConfig(unit=unit_of(args))


def csv_layout(args: argparse.Namespace) -> Any:
    """The :class:`~mocap_calib.io.csv_layout.CsvLayout` of the options."""
    from mocap_calib.io.csv_layout import CsvLayout, parse_columns, parse_where

    columns = parse_columns(args.columns) if getattr(args, 'columns', None) else {}
    return CsvLayout(
        columns=columns,
        where=parse_where(getattr(args, 'where', None) or []),
        origin=getattr(args, 'origin', 'opencv'),
    )


def relative_gates(args: argparse.Namespace) -> Any:
    """The :class:`~mocap_calib.core.matching.relative.RelativeGates` of ``--gates``."""
    from mocap_calib.core.matching.relative import RelativeGates

    text = getattr(args, 'gates', None)
    if not text:
        return RelativeGates()
    items: dict[str, object] = {}
    for item in text.split(','):
        name, sep, value = item.partition('=')
        if not sep or not name.strip():
            raise ConfigError(f'--gates: expected NAME=VALUE, got {item!r}')
        items[name.strip()] = value.strip()
    return RelativeGates.from_mapping(items, source='--gates')


def rate_hz(args: argparse.Namespace) -> float | None:
    """``--rate``, checked."""
    rate = getattr(args, 'rate', None)
    if rate is not None and not rate > 0:
        raise ConfigError(f'--rate must be > 0 Hz, got {rate}')
    return rate


def _sizes_of_options(args: argparse.Namespace) -> tuple[dict[str, Any], Any, bool]:
    """(per-camera sizes, size of every camera, names from --image-size are strict)."""
    from mocap_calib.core.image_size import parse_image_size_option
    from mocap_calib.io.cameras_file import read_cameras_file

    per: dict[str, Any] = {}
    every = None
    if getattr(args, 'cameras', None) is not None:
        per.update(read_cameras_file(args.cameras))
    named: dict[str, Any] = {}
    if getattr(args, 'image_size', None):
        every, named = parse_image_size_option(args.image_size)
    return {**per, **named}, every, named


def resolve_sizes(
    args: argparse.Namespace,
    names: Sequence[str],
    observations: Sequence[Any],
    recording: dict[str, Any] | None = None,
) -> Any:
    """:func:`~mocap_calib.core.image_size.resolve_image_sizes` of the options; warns."""
    from mocap_calib.core.image_size import resolve_image_sizes

    per, every, named = _sizes_of_options(args)
    unknown = [n for n in named if n not in names]
    if unknown:
        raise ConfigError(
            f'--image-size names {unknown}, which are not cameras of the data {list(names)}'
        )
    sizes = resolve_image_sizes(
        names,
        per_camera=per,
        every_camera=every,
        recording=recording,
        observations=observations,
        strict_names=False,
    )
    if sizes.warning:
        defer_warning(args, f'warning: {sizes.warning}')
    return sizes


def defer_warning(args: argparse.Namespace, text: str) -> None:
    """Keep a warning for :func:`print_warnings`: a run that fails prints one error line."""
    args.__dict__.setdefault('deferred_warnings', []).append(text)


def print_warnings(args: argparse.Namespace) -> None:
    """Print the deferred warnings on stderr (after a run's summary)."""
    for text in args.__dict__.pop('deferred_warnings', []):
        print(text, file=sys.stderr)


def read_csv_takes(
    args: argparse.Namespace, paths: Sequence[Path]
) -> tuple[list[Any], list[tuple[int, int]]]:
    """Read observation CSVs of one rig (cameras named by the first file) with their sizes.

    Returns:
        (one Observations per path, (width, height) per camera).

    Raises:
        ObservationError: from the reader (file, line, camera, frame), e.g. a blob outside
            its camera's image.
    """
    from mocap_calib.cli.common import _csv_options
    from mocap_calib.io.csvfiles import read_observations

    layout = csv_layout(args)
    limits = _csv_options(args)
    first = read_observations(paths[0], layout=layout, **limits)
    names = first.camera_names
    per, every, _ = _sizes_of_options(args)
    known = every is not None or all(n in per for n in names)
    if known:
        sizes = resolve_sizes(args, names, [])
    else:
        loose = [first] + [
            read_observations(p, camera_names=names, layout=layout, **limits) for p in paths[1:]
        ]
        sizes = resolve_sizes(args, names, loose)
        if all(s == 'inferred' for s in sizes.source):
            return loose, list(sizes.sizes_px)  # inferred sizes hold every blob
    takes = [
        read_observations(
            p, camera_names=names, image_sizes_px=sizes.sizes_px, layout=layout, **limits
        )
        for p in paths
    ]
    return takes, list(sizes.sizes_px)
