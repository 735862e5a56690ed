"""Linear algebra shared by the damped least-squares solvers."""

from __future__ import annotations

from functools import cache

import numpy as np

__all__ = ["DampedFactor", "factor_damped", "solve_damped", "solve_damped_batch"]


@cache
def _cholesky_routines() -> tuple:
    # scipy.linalg costs a quarter of a second to import: load it on first use, not with the
    # command line.
    from scipy.linalg.lapack import dpotrf, dpotrs

    return dpotrf, dpotrs


class DampedFactor:
    """Factorisation of one damped matrix ``M = JᵀJ + μD``, reusable for several right-hand sides.

    Cholesky is tried first: ``M`` is symmetric positive definite whenever μ > 0 and D > 0. It
    calls LAPACK ``dpotrf``/``dpotrs`` directly, the routines behind ``scipy.linalg.cho_factor``
    and ``cho_solve`` (same results, without their per-call checks, which cost more than the
    factorisation itself for the small matrices of network training). If it fails (μ = 0 with a
    rank-deficient J, or round-off), or a solve with it is not finite, :meth:`solve` falls back
    to a symmetric eigen-decomposition (computed once, on first need) that discards eigenvalues
    below machine precision relative to the largest, giving the minimum-norm solution instead of
    a wild step.

    Parameters
    ----------
    jtj : ndarray, shape (n, n)
        Gauss–Newton matrix JᵀJ (not modified).
    mu : float
        Damping factor μ ≥ 0.
    damping : ndarray, shape (n,), optional
        Diagonal D of the damping term; identity when omitted (MATLAB ``trainlm``), ``diag(JᵀJ)``
        for Marquardt's scaling.
    """

    def __init__(self, jtj: np.ndarray, mu: float, damping: np.ndarray | None = None) -> None:
        n = jtj.shape[0]
        matrix = jtj.copy()
        if damping is None:
            matrix.flat[:: n + 1] += mu
        else:
            matrix.flat[:: n + 1] += mu * damping
        self.matrix = matrix
        dpotrf, _ = _cholesky_routines()
        factor, info = dpotrf(matrix, lower=1, clean=0)
        self._cholesky: np.ndarray | None = factor if info == 0 else None
        self._eigen: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def cholesky(self) -> bool:
        """Whether the Cholesky factorisation succeeded."""
        return self._cholesky is not None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve ``(JᵀJ + μD) x = rhs``.

        Parameters
        ----------
        rhs : ndarray, shape (n,)

        Returns
        -------
        ndarray, shape (n,)
            The Cholesky solution, or the minimum-norm eigen-decomposition solution when the
            Cholesky factorisation failed or gave non-finite values.
        """
        if self._cholesky is not None:
            _, dpotrs = _cholesky_routines()
            x, info = dpotrs(self._cholesky, rhs, lower=1)
            if info == 0 and np.isfinite(x).all():
                return x
        if self._eigen is None:
            eigenvalues, eigenvectors = np.linalg.eigh(self.matrix)
            n = eigenvalues.shape[0]
            cutoff = np.finfo(float).eps * n * max(abs(eigenvalues).max(), np.finfo(float).tiny)
            keep = eigenvalues > cutoff
            self._eigen = (eigenvalues[keep], eigenvectors[:, keep])
        values, vectors = self._eigen
        return vectors @ (vectors.T @ rhs / values)


def factor_damped(jtj: np.ndarray, mu: float, damping: np.ndarray | None = None) -> DampedFactor:
    """Factorise ``JᵀJ + μD`` once for the step and any further solves (geodesic acceleration).

    See :class:`DampedFactor` for the parameters and the fallback.
    """
    return DampedFactor(jtj, mu, damping)


def solve_damped(
    jtj: np.ndarray, gradient: np.ndarray, mu: float, damping: np.ndarray | None = None
) -> np.ndarray:
    """Solve the damped normal equations ``(JᵀJ + μ D) Δ = −g`` for the step ``Δ``.

    Cholesky factorisation is tried first (the matrix is symmetric positive definite whenever
    μ > 0 and D > 0). If it fails (μ = 0 with a rank-deficient J, or round-off), the step falls
    back to a symmetric eigen-decomposition that discards eigenvalues below machine precision
    relative to the largest, giving the minimum-norm solution instead of a wild step. This is
    ``factor_damped(jtj, mu, damping).solve(-gradient)``.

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
    return DampedFactor(jtj, mu, damping).solve(-gradient)


def solve_damped_batch(jtj: np.ndarray, rhs: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Solve ``(JᵀJ_b + μ_b I) x_b = rhs_b`` for a batch of independent problems.

    Each member is solved by :class:`DampedFactor` on its own (Cholesky, with the minimum-norm
    eigen-decomposition fallback), so a member's step never depends on the others and equals
    the single-problem solve bit for bit; the matrices are small (one network's weights), so the
    loop over members costs little next to forming them.

    Parameters
    ----------
    jtj : ndarray, shape (B, n, n)
        Gauss–Newton matrices.
    rhs : ndarray, shape (B, n)
        Right-hand sides.
    mu : ndarray, shape (B,)
        Damping factors μ ≥ 0 (identity damping).

    Returns
    -------
    ndarray, shape (B, n)
    """
    return np.stack([DampedFactor(m, u).solve(b) for m, b, u in zip(jtj, rhs, mu, strict=True)])
