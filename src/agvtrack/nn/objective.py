"""The training objective shared by every algorithm of :func:`agvtrack.nn.train`.

The processed data subsets, the SSE of each, and for the training set the gradient, ``JᵀJ`` and
``Jᵀe`` (whole Jacobian or accumulated over row blocks), and the geodesic right-hand side.
"""

from __future__ import annotations

import math

import numpy as np

from agvtrack.nn.network import MLP

__all__ = ["Objective"]


class Objective:
    """Processed data subsets and the SSE, gradient and JᵀJ/Jᵀe of the training set.

    The subsets are processed and copied once per :func:`train` call. Forward passes write into
    buffers allocated here (one set per data subset, and one for geodesic probes in lean
    memory), and with one block the last
    training-set pass is kept with the point it was made at (``_fwd_at``), so that the Jacobian
    at an accepted trial point reuses the trial's forward pass instead of repeating it. All of
    this only avoids allocation and repeated work: the values are bit-identical to evaluating
    every pass afresh.
    """

    def __init__(
        self,
        net: MLP,
        xp: np.ndarray,
        tp: np.ndarray,
        parts: tuple[np.ndarray, np.ndarray, np.ndarray],
        scale: np.ndarray,
        memory: str,
        block_size: int,
    ) -> None:
        self.net = net
        self.sets = [
            (np.ascontiguousarray(xp[idx]), np.ascontiguousarray(tp[idx])) for idx in parts
        ]
        self.scale = scale
        self.scale2 = scale * scale
        self.m = tp.shape[1]
        self.n_err = self.sets[0][1].size
        n_train = self.sets[0][0].shape[0]
        self.block = n_train if memory == "full" else max(1, int(block_size))
        rows = min(self.block, n_train)
        self._jac = np.empty((rows * self.m, net.n_params))
        # full memory: the Jacobian and residuals of the last ``jejj`` point stay in
        # ``_jac``/``_res`` (``_at`` is that point), for the geodesic acceleration
        self._res = np.empty(rows * self.m)
        self._at: np.ndarray | None = None
        # per subset: forward buffers and an error buffer of one block
        self._fwd = []
        self._err = []
        for x_set, _ in self.sets:
            set_rows = min(self.block, x_set.shape[0])
            self._fwd.append(net._forward_buffers(set_rows))
            self._err.append(np.empty((set_rows, self.m)))
        self._probe_fwd = net._forward_buffers(rows)
        self._probe_err = np.empty((rows, self.m))
        # the training-set forward pass held in ``_fwd[0]`` (one block only), the array it was
        # made for and a copy of it (the pass is reused only for that array, unchanged)
        self._fwd_at: np.ndarray | None = None
        self._fwd_ref: np.ndarray | None = None
        self._fwd_ns: list[np.ndarray] = []
        self._fwd_acts: list[np.ndarray] = []

    def _slices(self, n: int) -> list[slice]:
        return [slice(i, min(i + self.block, n)) for i in range(0, n, self.block)]

    def _train_forward(self, theta: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Forward pass of the whole training set (one block) into ``_fwd[0]``, reused."""
        # a trial point is a new array: the identity test spares the comparison for the others
        if theta is self._fwd_ref and np.array_equal(self._fwd_at, theta):
            return self._fwd_ns, self._fwd_acts
        self._fwd_ns, self._fwd_acts = self.net._forward(self.sets[0][0], theta, self._fwd[0])
        self._fwd_ref, self._fwd_at = theta, theta.copy()
        return self._fwd_ns, self._fwd_acts

    def sse_out(self, theta: np.ndarray, which: int) -> np.ndarray:
        """Per-output SSE of the normalised errors of set ``which`` (0 train, 1 val, 2 test)."""
        xp, tp = self.sets[which]
        if xp.shape[0] <= self.block:
            if which == 0:
                y = self._train_forward(theta)[1][-1]
            else:
                y = self.net._forward(xp, theta, self._fwd[which])[1][-1]
            e = np.subtract(tp, y, out=self._err[which][: xp.shape[0]])
            return np.einsum("pm,pm->m", e, e)
        if which == 0:
            self._fwd_ref = self._fwd_at = None  # the buffers are about to hold blocks
        s = np.zeros(self.m)
        for sl in self._slices(xp.shape[0]):
            y = self.net._forward(xp[sl], theta, self._fwd[which])[1][-1]
            e = np.subtract(tp[sl], y, out=self._err[which][: sl.stop - sl.start])
            s += np.einsum("pm,pm->m", e, e)
        return s

    def mse(self, theta: np.ndarray, which: int) -> float:
        """MSE in performance units of a set (NaN when empty)."""
        n = self.sets[which][1].size
        if n == 0:
            return math.nan
        return float(self.sse_out(theta, which) @ self.scale2) / n

    def jejj(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(per-output normalised SSE, Jᵀe, JᵀJ)`` of the training set, e = scaled errors."""
        xp, tp = self.sets[0]
        n = self.net.n_params
        je = np.zeros(n)
        jj = np.zeros((n, n))
        s = np.zeros(self.m)
        single = self.block >= xp.shape[0]
        if not single:
            self._fwd_ref = self._fwd_at = None
        for sl in self._slices(xp.shape[0]):
            rows = (sl.stop - sl.start) * self.m
            if single:
                fwd = self._train_forward(theta)
            else:
                fwd = self.net._forward(xp[sl], theta, self._fwd[0])
            jac, y = self.net._jacobian_processed(
                xp[sl], theta, self.scale, self._jac[:rows], forward=fwd
            )
            e = np.subtract(tp[sl], y, out=self._err[0][: sl.stop - sl.start])
            s += np.einsum("pm,pm->m", e, e)
            r = np.multiply(e, self.scale, out=self._res[:rows].reshape(e.shape)).reshape(-1)
            # J here is d(scale·y)/dθ = −d e/dθ, so Jᵀe (MATLAB's je) = −Jᵀr
            je -= jac.T @ r
            jj += jac.T @ jac
        self._at = theta.copy() if single else None
        return s, je, jj

    def geodesic_rhs(
        self, theta: np.ndarray, velocity: np.ndarray, h: float, jj: np.ndarray
    ) -> np.ndarray:
        """``Jₑᵀ r_vv`` of the training set (e = scaled errors, Jₑ = ∂e/∂θ), unnormalised.

        ``r_vv = (2/h)[(e(θ + hv) − e(θ))/h − Jₑv]`` is the second directional derivative of the
        errors along ``v``, and ``Jₑᵀ r_vv = (2/h)[Jₑᵀ(e(θ + hv) − e(θ))/h − JₑᵀJₑ v]`` needs one
        error evaluation and one product with ``Jₑᵀ`` (``jj`` = JₑᵀJₑ at θ). Full memory reuses the
        Jacobian and errors of the last :meth:`jejj` call at ``theta``; lean memory recomputes
        them block by block (one Jacobian pass per call).
        """
        xp, tp = self.sets[0]
        probe = theta + h * velocity
        jt_diff = np.zeros(self.net.n_params)
        stored = self._at is not None and np.array_equal(self._at, theta)
        if not stored:
            self._at = None  # the buffers are about to hold another point's Jacobian
            self._fwd_ref = self._fwd_at = None
        for sl in self._slices(xp.shape[0]):
            p = sl.stop - sl.start
            rows = p * self.m
            if stored:
                jac, r = self._jac[:rows], self._res[:rows]
            else:
                fwd = self.net._forward(xp[sl], theta, self._fwd[0])
                jac, y = self.net._jacobian_processed(
                    xp[sl], theta, self.scale, self._jac[:rows], forward=fwd
                )
                r = ((tp[sl] - y) * self.scale).reshape(-1)
            if stored and self.block >= xp.shape[0]:
                y_h = self._train_forward(probe)[1][-1]
            else:
                y_h = self.net._forward(xp[sl], probe, self._probe_fwd)[1][-1]
            e_h = np.subtract(tp[sl], y_h, out=self._probe_err[:p])
            e_h *= self.scale
            diff = e_h.reshape(-1)
            diff -= r
            # Jₑ = −jac
            jt_diff -= jac.T @ diff
        return (2.0 / h) * (jt_diff / h - jj @ velocity)

    def grad(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(per-output normalised SSE, ∂SSE/∂θ)`` of the training set."""
        xp, tp = self.sets[0]
        g = np.zeros(self.net.n_params)
        s = np.zeros(self.m)
        for sl in self._slices(xp.shape[0]):
            sb, gb = self.net._gradient_processed(xp[sl], tp[sl], self.scale, theta)
            g += gb
            s += sb
        return s, g
