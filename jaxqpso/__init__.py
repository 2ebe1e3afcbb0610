"""jaxqpso: batched joint-space trajectory planning with an improved quantum-behaved particle swarm.

The public API is what this module re-exports; everything else lives in private modules.
"""

from jaxqpso._bernstein import evaluate, quintic_coeffs
from jaxqpso._certificate import Certificate
from jaxqpso._certificate import certify_any as certify
from jaxqpso._chunked import plan_segments_chunked
from jaxqpso._duration import DurationResult, duration_bounds, minimum_duration
from jaxqpso._exchange import ExchangeSettings
from jaxqpso._io import (
    InputFileError,
    PlanWriter,
    iter_segment_chunks,
    read_path,
    read_plans,
    read_segments,
    write_plans,
    write_samples,
)
from jaxqpso._iqpso import iqpso
from jaxqpso._minimize import OptimizeResult, minimize
from jaxqpso._path import PathPlan, plan_path, sample_path
from jaxqpso._problem import SegmentProblem
from jaxqpso._pso import PSOState, pso
from jaxqpso._qpso import qpso
from jaxqpso._retime import RetimedPath, retime_path
from jaxqpso._segment import (
    SegmentPlan,
    cpu_compiler_options,
    default_num_iters,
    default_num_particles,
    default_solver,
    default_tile,
    plan_segments,
    set_quick_compile_tile,
)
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
from jaxqpso._swarm_common import SwarmState, deb_better
from jaxqpso._validate import InvalidInputError, check_key, check_path, check_segment_problem

__version__ = "0.1.0"

__all__ = [
    "Certificate",
    "CubicSpline",
    "DurationResult",
    "ExchangeSettings",
    "HelixMotion",
    "InputFileError",
    "InvalidInputError",
    "OptimizeResult",
    "PSOState",
    "PathPlan",
    "PlanWriter",
    "RetimedPath",
    "SegmentPlan",
    "SegmentProblem",
    "StewartPlatform",
    "SwarmState",
    "certify",
    "check_key",
    "check_path",
    "check_segment_problem",
    "cpu_compiler_options",
    "cubic_spline",
    "default_num_iters",
    "default_num_particles",
    "default_solver",
    "default_tile",
    "deb_better",
    "duration_bounds",
    "evaluate",
    "evaluate_spline",
    "helix_limb_motion",
    "helix_motion",
    "helix_pose",
    "iqpso",
    "iter_segment_chunks",
    "minimize",
    "minimum_duration",
    "plan_path",
    "plan_segments",
    "plan_segments_chunked",
    "pose_error",
    "pso",
    "qpso",
    "quintic_coeffs",
    "read_path",
    "read_plans",
    "read_segments",
    "retime_path",
    "sample_path",
    "set_quick_compile_tile",
    "stewart_fk",
    "stewart_ik",
    "stewart_limb_rates",
    "stewart_platform",
    "write_plans",
    "write_samples",
]
