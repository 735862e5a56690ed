"""Least-squares optimisation: Levenberg–Marquardt and the shared damped solve.

The public names are those of :mod:`agvtrack.optim.lm` (the iteration, its damping rules and
geodesic acceleration) and :func:`~agvtrack.optim.linalg.solve_damped`.
"""

from agvtrack.optim import lm as _lm
from agvtrack.optim.linalg import solve_damped
from agvtrack.optim.lm import *  # noqa: F403 - the package re-exports lm's public names

__all__ = [*_lm.__all__, "solve_damped"]
