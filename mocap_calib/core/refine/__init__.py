"""Refinement: the comprehensive cost, LM and AIRLS solvers (paper eq. 3-12)."""

from __future__ import annotations

from mocap_calib.core.refine import airls as _airls
from mocap_calib.core.refine import airls_projection as _airls_projection
from mocap_calib.core.refine import config as _config
from mocap_calib.core.refine import cost as _cost
from mocap_calib.core.refine import cost_stats as _cost_stats
from mocap_calib.core.refine import fixing as _fixing
from mocap_calib.core.refine import in_mm as _in_mm
from mocap_calib.core.refine import lm as _lm
from mocap_calib.core.refine import optimize as _optimize
from mocap_calib.core.refine import parameters as _parameters
from mocap_calib.core.refine import problem as _problem
from mocap_calib.core.refine import projection as _projection
from mocap_calib.core.refine.airls import *  # noqa: F403
from mocap_calib.core.refine.airls_projection import *  # noqa: F403
from mocap_calib.core.refine.config import *  # noqa: F403
from mocap_calib.core.refine.cost import *  # noqa: F403
from mocap_calib.core.refine.cost_stats import *  # noqa: F403
from mocap_calib.core.refine.fixing import *  # noqa: F403
from mocap_calib.core.refine.in_mm import *  # noqa: F403
from mocap_calib.core.refine.lm import *  # noqa: F403
from mocap_calib.core.refine.optimize import *  # noqa: F403
from mocap_calib.core.refine.parameters import *  # noqa: F403
from mocap_calib.core.refine.problem import *  # noqa: F403
from mocap_calib.core.refine.projection import *  # noqa: F403

# the public names of every module, once each (a module may re-export another's)
__all__ = list(
    dict.fromkeys(
        [
            *_airls.__all__,
            *_airls_projection.__all__,
            *_config.__all__,
            *_cost.__all__,
            *_cost_stats.__all__,
            *_fixing.__all__,
            *_in_mm.__all__,
            *_lm.__all__,
            *_optimize.__all__,
            *_parameters.__all__,
            *_problem.__all__,
            *_projection.__all__,
        ]
    )
)
