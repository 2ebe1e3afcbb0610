"""jaxqpso: batched joint-space trajectory planning with an improved quantum-behaved particle swarm.

The public API is what this module re-exports; everything else lives in private modules.
"""

from jaxqpso._problem import SegmentProblem
from jaxqpso._spline import CubicSpline, cubic_spline, evaluate_spline
from jaxqpso._stewart import (
    HelixMotion,
    StewartPlatform,
    helix_limb_motion,
    helix_motion,
    helix_pose,
    pose_error,
    stewart_fk,
    stewart_ik,
    stewart_limb_rates,
    stewart_platform,
)

__version__ = "0.1.0"

__all__ = [
    "CubicSpline",
    "HelixMotion",
    "SegmentProblem",
    "StewartPlatform",
    "cubic_spline",
    "evaluate_spline",
    "helix_limb_motion",
    "helix_motion",
    "helix_pose",
    "pose_error",
    "stewart_fk",
    "stewart_ik",
    "stewart_limb_rates",
    "stewart_platform",
]
