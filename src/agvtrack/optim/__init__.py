"""Least-squares optimisation: Levenberg–Marquardt and the shared damped solve."""

from agvtrack.optim.linalg import solve_damped
from agvtrack.optim.lm import (
    DAMPING_RULES,
    SCALINGS,
    TRAINLM,
    LMHistory,
    LMIteration,
    LMResult,
    LMStatus,
    finite_difference_jacobian,
    levenberg_marquardt,
)

__all__ = [
    "DAMPING_RULES",
    "SCALINGS",
    "TRAINLM",
    "LMHistory",
    "LMIteration",
    "LMResult",
    "LMStatus",
    "finite_difference_jacobian",
    "levenberg_marquardt",
    "solve_damped",
]
