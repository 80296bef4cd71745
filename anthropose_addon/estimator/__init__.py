"""The Anthropose estimator: pure numpy/scipy, no Blender.

Barron & Kakadiaris, *Estimating Anthropometry and Pose from a Single
Uncalibrated Image*, CVIU 2001.
"""

from .errors import AnthroposeError, ObservationError, PopulationError
from . import skeleton

__all__ = ["AnthroposeError", "ObservationError", "PopulationError", "skeleton"]
