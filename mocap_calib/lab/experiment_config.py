"""Configuration of the paper's simulated experiments (:class:`ExperimentConfig`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from mocap_calib.core.checks import check_field_types
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.refine.airls import AIRLSConfig
from mocap_calib.core.refine.lm import LMConfig
from mocap_calib.core.refine.optimize import RefineConfig
from mocap_calib.lab.simulate import SimConfig
from mocap_calib.lab.stats import (
    ALPHA,
)

__all__ = ['EXPERIMENT_SEED', 'ExperimentConfig']


EXPERIMENT_SEED = 20240867
"""Named seed of the experiments (the sample bags' seed; trial i uses ``seed + i``)."""


# --------------------------------------------------------------------------------------
# the experiments


@dataclass(frozen=True, slots=True, kw_only=True)
class ExperimentConfig:
    """What :func:`run_experiments` runs. Keyword-only, validated on construction.

    Attributes:
        preset: simulated rig (:data:`~mocap_calib.lab.simulate.PRESETS`; the paper's
            4 cameras: ``paper4``).
        seed: named seed; trial i simulates from ``seed + i``.
        trials: independent sessions of Table 3 (paper: 5). Tables 1, 2 and the
            sensitivity analysis use the first.
        static_frames, wand_frames, validation_frames: frames per take (paper: ~1000).
        validation_lengths_mm: validation wands (paper: 390 and 500 mm).
        noise_px, dropout, ghost_rate: the simulator's blob artefacts.
        sensitivity: ``all`` (every combination, Figure 4 / S1), ``reduced`` (each single
            term and all four) or ``none``.
        refine: settings of every refinement.
        alpha: significance level of the tests (paper: 0.05).
        quick: a reduced smoke configuration (not for comparison with the paper).
    """

    preset: str = 'paper4'
    seed: int = EXPERIMENT_SEED
    trials: int = 5
    static_frames: int = 30
    wand_frames: int = 1000
    validation_frames: int = 1000
    validation_lengths_mm: tuple[float, ...] = (390.0, 500.0)
    noise_px: float = 0.15
    dropout: float = 0.03
    ghost_rate: float = 0.01
    sensitivity: str = 'all'
    refine: RefineConfig = field(default_factory=RefineConfig)
    alpha: float = ALPHA
    quick: bool = False

    def __post_init__(self) -> None:
        check_field_types(self, 'experiment parameter')
        if self.trials < 2:
            raise ConfigError(f'trials must be >= 2 (ANOVA needs them), got {self.trials}')
        if self.sensitivity not in ('all', 'reduced', 'none'):
            raise ConfigError(
                f"sensitivity must be 'all', 'reduced' or 'none', got {self.sensitivity!r}"
            )
        if not 0 < self.alpha < 1:
            raise ConfigError(f'alpha must be in (0, 1), got {self.alpha}')
        if not self.validation_lengths_mm:
            raise ConfigError('validation_lengths_mm: at least one validation wand is needed')
        if self.wand_frames < self.refine.min_wand_frames:
            raise ConfigError(
                f'wand_frames ({self.wand_frames}) < refine.min_wand_frames '
                f'({self.refine.min_wand_frames})'
            )
        if self.validation_frames < 1:
            raise ConfigError(f'validation_frames must be >= 1, got {self.validation_frames}')
        # the simulator validates the rest
        self.sim_config()

    @classmethod
    def quick_config(cls, *, seed: int = EXPERIMENT_SEED) -> ExperimentConfig:
        """The ``--quick`` configuration: 2 trials, 60 wand and validation frames, capped
        AIRLS / LM iterations, the reduced sensitivity analysis (~10 s on one core)."""
        fast = RefineConfig(
            airls=AIRLSConfig(max_iterations=3, lm=LMConfig(max_iterations=5, ftol=1e-6)),
            lm=LMConfig(max_iterations=12, ftol=1e-8),
        )
        return cls(
            seed=seed,
            trials=2,
            static_frames=10,
            wand_frames=60,
            validation_frames=60,
            sensitivity='reduced',
            refine=fast,
            quick=True,
        )

    @property
    def seeds(self) -> tuple[int, ...]:
        """The trials' seeds."""
        return tuple(self.seed + i for i in range(self.trials))

    def sim_config(self) -> SimConfig:
        """The simulator's configuration (the same for every trial; the seed differs)."""
        return SimConfig(
            preset=self.preset,
            noise_px=self.noise_px,
            dropout=self.dropout,
            ghost_rate=self.ghost_rate,
            static_frames=self.static_frames,
            wand_frames=self.wand_frames,
            validation_frames=self.validation_frames,
            validation_lengths_mm=self.validation_lengths_mm,
        )

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary (the refinement settings by their key figures)."""
        return {
            'preset': self.preset,
            'seed': self.seed,
            'seeds': list(self.seeds),
            'trials': self.trials,
            'static_frames': self.static_frames,
            'wand_frames': self.wand_frames,
            'validation_frames': self.validation_frames,
            'validation_lengths_mm': list(self.validation_lengths_mm),
            'noise_px': self.noise_px,
            'dropout': self.dropout,
            'ghost_rate': self.ghost_rate,
            'sensitivity': self.sensitivity,
            'alpha': self.alpha,
            'quick': self.quick,
            'airls_max_iterations': self.refine.airls.max_iterations,
            'airls_lm_max_iterations': self.refine.airls.lm.max_iterations,
            'airls_inner_max_iterations': self.refine.airls.inner_max_iterations,
            'lm_max_iterations': self.refine.lm.max_iterations,
            'ridge': self.refine.ridge,
        }
