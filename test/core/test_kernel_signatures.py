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

from types import ModuleType

import numpy as np
import pytest

from mocap_calib.core import compiled
from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, simulate_session

numba = pytest.importorskip('numba')


def _signatures(modules: list[ModuleType]) -> dict[str, set[object]]:
    """Every numba dispatcher of ``modules`` -> its compiled signatures."""
    return {
        f'{m.__name__}.{name}': set(obj.signatures)
        for m in modules
        for name, obj in vars(m).items()
        if isinstance(obj, numba.core.dispatcher.Dispatcher)
    }


class _Compiles:
    """What a run makes the JIT compile: on the JIT path the signatures added to the kernel
    modules' dispatchers since ``warm()``; with the extension loaded (core.compiled) the
    calls no built entry fits (each one numba imported and compiled in a user's first
    command). The two are the same question: was the run's every call warmed."""

    def __init__(self) -> None:
        self.aot = compiled.status().path == 'aot'
        self.modules = compiled.warm_all()  # what ./run setup runs
        self.before = self._now()

    def _now(self) -> dict[str, set[object]]:
        if self.aot:
            return {'fallbacks': set(compiled.status().fallbacks)}
        return _signatures(self.modules)

    def added(self) -> dict[str, set[object]]:
        after = self._now()
        return {k: after[k] - self.before[k] for k in after if after[k] - self.before[k]}


def _skip_numpy_paths() -> None:
    from mocap_calib.core.matching import assignment, tracking
    from mocap_calib.core.refine import projection

    if not (assignment.COMPILED and tracking.COMPILED and projection.COMPILED):
        pytest.skip('MOCAP_CALIB_NUMBA=0: the numpy paths')


def test_calibration_adds_no_kernel_signature() -> None:
    _skip_numpy_paths()
    compiles = _Compiles()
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
    added = compiles.added()
    assert not added, f'compiled again in a calibration (not by warm()): {added}'


def test_live_matching_adds_no_kernel_signature() -> None:
    """Frames pushed one by one with read-only arrays, as the matcher node's messages
    give them (the single-frame kernels, the tracker's general step)."""
    _skip_numpy_paths()
    from mocap_calib.core.matching.config import MatcherConfig
    from mocap_calib.core.matching.streaming import Matcher
    from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM
    from mocap_calib.lab.simulate import dlt_rig

    compiles = _Compiles()
    session = simulate_session(
        SimConfig(preset='ring8', wand_frames=40, validation_frames=0, ghost_rate=0.5),
        np.random.default_rng(8),
    )
    obs = session.wand.observations
    matcher = Matcher(dlt_rig(session), MatcherConfig(wand_length_mm=PAPER_WAND_LENGTH_MM))
    measured = 0
    for frame in np.unique(obs.frame):
        out = matcher.push(obs.take(np.flatnonzero(obs.frame == frame)))
        measured += int(out.point_measured.any())
    assert measured > 20
    added = compiles.added()
    assert not added, f'compiled again by live frames (not by warm()): {added}'
