"""The Anthropose estimator: pure numpy/scipy, no Blender.

Barron & Kakadiaris, *Estimating Anthropometry and Pose from a Single
Uncalibrated Image*, CVIU 2001.  Algorithm 2 of the paper:

1. the user's clicks and parallel marks (:mod:`.formats`);
2. initial lengths, bounds and ratio bands (:mod:`.lengths`, §4.2) from the
   cadre family and the covering set (:mod:`.anthropometry`, §3.4-3.5);
3. initial poses from the two depth solutions of every segment, pruned by
   the joint limits (:mod:`.step3_initial_poses`, :mod:`.limits`, §4.4);
4. the constrained minimisation over lengths and angles and the ranking
   (:mod:`.step4_minimise`, §4.3): the objective's named blocks
   (:mod:`.objective`) over the parameter vector (:mod:`.layout`), minimised
   by a batched Levenberg-Marquardt (:mod:`.lm`).

:func:`.solver.solve` runs Steps 3 and 4 in order.

Use :func:`estimate` (JSON in, JSON out) or ``python -m anthropose_addon.estimator``.
"""

from .errors import AnthroposeError, ObservationError, PopulationError
from . import skeleton
from . import anthropometry
from .anthropometry import (POPULATIONS, CadreFamily, CoveringSet, Population, RatioStats,
                            cadre_family, covering_set, length_sigma, load_population, ratio_stats)
from .lengths import InitialLengths, initial_lengths
from .limits import joint_limits
from .formats import ESTIMATE_FORMAT, OBSERVATION_FORMAT, parse_observation
from .api import METHODS, estimate

__version__ = "0.1.0"

__all__ = [
    "estimate", "METHODS", "ESTIMATE_FORMAT", "OBSERVATION_FORMAT", "parse_observation",
    "AnthroposeError", "ObservationError", "PopulationError", "skeleton", "anthropometry",
    "POPULATIONS", "Population", "CadreFamily", "CoveringSet", "InitialLengths", "RatioStats",
    "load_population", "cadre_family", "covering_set", "initial_lengths", "length_sigma", "ratio_stats",
    "joint_limits", "__version__",
]
