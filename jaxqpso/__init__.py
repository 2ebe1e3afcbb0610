"""jaxqpso: batched joint-space trajectory planning with an improved quantum-behaved particle swarm.

The public API is what this module re-exports; everything else lives in private modules.
"""

from jaxqpso._problem import SegmentProblem

__version__ = "0.1.0"

__all__ = [
    "SegmentProblem",
]
