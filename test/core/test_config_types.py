"""Every config dataclass refuses a value of the wrong type (issue 16, item 7).

``lm: {max_iterations: 2.5}`` was a TypeError deep in lm.py, ``true`` was taken as 1: each
config now checks its field types on construction (``check_field_types``) and the message
names the field.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any

import pytest

from mocap_calib.core.detection.config import DetectorConfig
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.sync import SyncConfig
from mocap_calib.core.monitoring import HealthConfig
from mocap_calib.core.pipeline import PipelineConfig
from mocap_calib.core.refine.airls import AIRLSConfig
from mocap_calib.core.refine.config import RefineConfig
from mocap_calib.core.refine.lm import LMConfig
from mocap_calib.core.rematch import RematchConfig
from mocap_calib.core.session_types import SessionConfig
from mocap_calib.core.static.calibrate import StaticConfig
from mocap_calib.core.static.labelling import LabelingConfig
from mocap_calib.core.static.resection import ResectionConfig
from mocap_calib.core.wand.calibrate import WandOnlyConfig
from mocap_calib.core.wand.start import WandInitConfig

CONFIGS: list[tuple[type, dict[str, Any]]] = [
    (LMConfig, {}),
    (AIRLSConfig, {}),
    (RefineConfig, {}),
    (GateConfig, {}),
    (SessionConfig, {}),
    (PipelineConfig, {}),
    (MatcherConfig, {}),
    (SyncConfig, {'camera_names': ('a', 'b')}),
    (DetectorConfig, {}),
    (StaticConfig, {}),
    (LabelingConfig, {}),
    (ResectionConfig, {}),
    (WandOnlyConfig, {}),
    (WandInitConfig, {}),
    (RematchConfig, {}),
    (HealthConfig, {}),
]


def _wrong_values(hint: Any) -> list[Any]:
    """Values of the wrong type for a field annotated ``hint`` (none for other hints)."""
    if hint is int:
        return [2.5, True, '3']
    if hint is float:
        return [True, '1.0', None]
    if hint is bool:
        return [1, 'yes']
    if hint is str:
        return [3, None]
    return []


@pytest.mark.parametrize('cls, required', CONFIGS, ids=[c.__name__ for c, _ in CONFIGS])
def test_every_config_refuses_values_of_the_wrong_type(cls: type, required: dict[str, Any]):
    """2.5 or true for an integer, a string for a number, ...: a ConfigError naming the
    field, never a TypeError later (issue 16, item 7: ``lm: {max_iterations: 2.5}``)."""
    cls(**required)  # the defaults are valid
    hints = typing.get_type_hints(cls)
    checked = 0
    for f in dataclasses.fields(cls):
        for bad in _wrong_values(hints[f.name]):
            with pytest.raises(ConfigError, match=repr(f.name)):
                cls(**{**required, f.name: bad})
            checked += 1
    assert checked > 0 or cls is PipelineConfig  # its fields are sections and Literal


@pytest.mark.parametrize('section', ['lm', 'airls'])
@pytest.mark.parametrize('value', [2.5, True, 'ten'])
def test_refine_mapping_refuses_a_non_integer_iteration_count(section: str, value: Any) -> None:
    data = {section: {'max_iterations': value}}
    with pytest.raises(ConfigError, match=rf"refine\.{section}: .*'max_iterations'"):
        RefineConfig.from_mapping(data)


@pytest.mark.parametrize(
    'key', ['ridge', 'outlier_factor', 'polish_handover_tol', 'frame_tolerance_mm']
)
def test_refine_numbers_refuse_true(key: str) -> None:
    with pytest.raises(ConfigError, match=f'refine.{key} must be a number'):
        RefineConfig.from_mapping({key: True})


def test_cli_refine_file_of_wrong_type_is_one_line_not_a_traceback(tmp_path: Path) -> None:
    from mocap_calib.io.yamlfiles import load_refine_config

    path = tmp_path / 'refine.yaml'
    path.write_text('lm: {max_iterations: 2.5}\n')
    with pytest.raises(ConfigError, match=r"refine\.lm: lm parameter 'max_iterations'"):
        load_refine_config(path)
