"""Linear algebra shared by the damped least-squares solvers."""

from __future__ import annotations

import numpy as np
import scipy.linalg


def solve_damped(
    jtj: np.ndarray, gradient: np.ndarray, mu: float, damping: np.ndarray | None = None
) -> np.ndarray:
    """Solve the damped normal equations ``(JᵀJ + μ D) Δ = −g`` for the step ``Δ``.

    Cholesky factorisation is tried first (the matrix is symmetric positive definite whenever
    μ > 0 and D > 0). If it fails (μ = 0 with a rank-deficient J, or round-off), the step falls
    back to a symmetric eigen-decomposition that discards eigenvalues below machine precision
    relative to the largest, giving the minimum-norm solution instead of a wild step.

    Parameters
    ----------
    jtj : ndarray, shape (n, n)
        Gauss–Newton matrix JᵀJ.
    gradient : ndarray, shape (n,)
        Gradient g = Jᵀe of ½‖e‖².
    mu : float
        Damping factor μ ≥ 0.
    damping : ndarray, shape (n,), optional
        Diagonal D of the damping term; identity when omitted (MATLAB ``trainlm``), ``diag(JᵀJ)``
        for Marquardt's scaling.

    Returns
    -------
    ndarray, shape (n,)
        The step Δ.
    """
    n = gradient.shape[0]
    matrix = jtj.copy()
    diag = np.ones(n) if damping is None else damping
    matrix[np.diag_indices(n)] += mu * diag
    try:
        factor = scipy.linalg.cho_factor(matrix, lower=True, check_finite=False)
        step = scipy.linalg.cho_solve(factor, -gradient, check_finite=False)
        if np.all(np.isfinite(step)):
            return step
    except np.linalg.LinAlgError:
        pass
    eigenvalues, eigenvectors = np.linalg.eigh(matrix)
    cutoff = np.finfo(float).eps * n * max(abs(eigenvalues).max(), np.finfo(float).tiny)
    keep = eigenvalues > cutoff
    coefficients = eigenvectors[:, keep].T @ (-gradient) / eigenvalues[keep]
    return eigenvectors[:, keep] @ coefficients
