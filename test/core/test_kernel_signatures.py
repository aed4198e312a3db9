"""A calibration calls every numba kernel with the types ``./run setup`` compiled.

``./run setup`` compiles the kernels into numba's cache by each module's ``warm()``; a
call of a kernel with other types (a read-only array, another dtype, a kernel ``warm()``
never reaches) is compiled again in the user's first command (seconds: the matcher's
``track_all`` made a first ``calibrate``'s matching stage 2.8 s against 0.45 s on the
second run). No timing here: the kernels' signatures after ``warm()`` against those after
a whole calibration (static frame, wand matching, AIRLS with its re-matching, a
validation take).
"""

from __future__ import annotations

import importlib
from types import ModuleType

import numpy as np
import pytest

from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, simulate_session

numba = pytest.importorskip('numba')

#: The modules whose ``warm()`` ``./run setup`` calls (step_kernels), in its order.
WARMED = (
    'mocap_calib.core.detection.kernels',
    'mocap_calib.core.matching.kernels',
    'mocap_calib.core.geometry.kernels',
    'mocap_calib.core.refine.kernels',
    'mocap_calib.core.refine.static_kernels',
)


def _signatures(modules: list[ModuleType]) -> dict[str, set[object]]:
    """Every numba dispatcher of ``modules`` -> its compiled signatures."""
    return {
        f'{m.__name__}.{name}': set(obj.signatures)
        for m in modules
        for name, obj in vars(m).items()
        if isinstance(obj, numba.core.dispatcher.Dispatcher)
    }


def test_calibration_adds_no_kernel_signature() -> None:
    from mocap_calib.core.matching import assignment, tracking
    from mocap_calib.core.refine import projection

    if not (assignment.COMPILED and tracking.COMPILED and projection.COMPILED):
        pytest.skip('MOCAP_CALIB_NUMBA=0: the numpy paths')
    modules = [importlib.import_module(name) for name in WARMED]
    for m in modules:
        m.warm()
    warmed = _signatures(modules)
    session = simulate_session(
        SimConfig(preset='paper4', wand_frames=150, validation_frames=60),
        np.random.default_rng(5),
    )
    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
    validation = {
        take.name: (take.observations, take.wand_length_mm) for take in session.validation
    }
    result = calibrate_offline(
        session.static.observations,
        session.wand.observations,
        THREE_AXIS_FRAME,
        sizes,
        PipelineConfig(method='airls'),
        validation=validation,
    )
    assert result.refined is not None and result.validation
    after = _signatures(modules)
    added = {k: after[k] - warmed[k] for k in after if after[k] - warmed[k]}
    assert not added, f'compiled again in a calibration (not by warm()): {added}'
