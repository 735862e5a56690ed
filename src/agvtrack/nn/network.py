"""Multi-layer perceptron with MATLAB-compatible parameters, processing and derivatives.

Layer ``l`` computes ``n_l = W_l a_{l−1} + b_l``, ``a_l = f_l(n_l)`` (paper eqs. 31–34) with
``W_l`` of shape ``(out, in)``. Samples are rows: ``X (P, n_in) → Y (P, n_out)``.

Parameter vector
----------------
All weights and biases live in one flat float64 vector :attr:`MLP.params`, in MATLAB's
``getwb`` order: for each layer in turn, its bias ``b_l`` and then its weight matrix ``W_l``
flattened **column-major** (``W_l[k, j]`` at offset ``j·out + k``). For a 3-7-1 network:
``[b1 (7), IW (7×3 → 21), b2 (1), LW (1×7 → 7)]``, 36 numbers. :attr:`MLP.weights` and
:attr:`MLP.biases` are views into that vector, so writing through them changes the network.

Processing
----------
Inputs and outputs pass through processing chains (default ``removeconstantrows`` then
``mapminmax`` to ``[−1, 1]``, as MATLAB's ``fitnet``), fitted by :meth:`MLP.configure` and stored
with the network. ``net(X)`` takes and returns ORIGINAL units; :meth:`MLP.forward_normalized`
works on processed inputs and outputs. Features removed by ``removeconstantrows`` shrink the
internal layer sizes (:attr:`MLP.sizes`) exactly as in MATLAB.

Derivatives
-----------
:meth:`MLP.jacobian` is the analytic Jacobian of the processed outputs with respect to all
parameters, vectorised over samples, rows ordered sample-major (``p·M + m``, paper eq. 53).
:meth:`MLP.gradient` back-propagates the MSE; :meth:`MLP.hessian` is the Hessian of the MSE
obtained by central differences of the analytic gradient (step ``ε^(1/3)·max(1, |w_i|)``,
relative accuracy ≈ 1e-10), then symmetrised.
"""

from __future__ import annotations

import copy as _copy
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from agvtrack.errors import ModelFileError
from agvtrack.io import read_json, write_json
from agvtrack.nn import layers
from agvtrack.nn.init import initialize_layers
from agvtrack.nn.layers import n_params as _n_params
from agvtrack.nn.layers import parameter_layout
from agvtrack.nn.preprocessing import MapMinMax, ProcessChain, RemoveConstantRows
from agvtrack.nn.transfer import TransferFunction, get_transfer

__all__ = ["MLP", "DEFAULT_PROCESSING", "PARAMETER_ORDER", "parameter_layout"]

DEFAULT_PROCESSING: tuple[str, ...] = ("removeconstantrows", "mapminmax")
PARAMETER_ORDER = "matlab-getwb: per layer, bias then weights column-major"
_NORMALIZATIONS = ("none", "standard")


def _check_sizes(layer_sizes: Sequence[int]) -> tuple[int, ...]:
    expected = "at least two positive integers [n_in, ..., n_out]"
    if isinstance(layer_sizes, str) or not isinstance(layer_sizes, Sequence | np.ndarray):
        raise ValueError(f"layer_sizes: got {layer_sizes!r}; expected {expected}")
    values = list(layer_sizes)
    # integers, or floats with an integer value (sizes read back from configuration files)
    whole = all(
        not isinstance(s, bool)
        and isinstance(s, int | float | np.integer | np.floating)
        and math.isfinite(s)
        and float(s) == int(s)
        for s in values
    )
    if not whole or len(values) < 2 or any(s < 1 for s in values):
        raise ValueError(f"layer_sizes: got {values!r}; expected {expected}")
    return tuple(int(s) for s in values)


class MLP:
    """Feed-forward network with MATLAB ``fitnet`` conventions.

    Parameters
    ----------
    layer_sizes : sequence of int
        ``[n_in, hidden..., n_out]`` in raw (unprocessed) units, e.g. ``[3, 7, 1]``.
    transfer : sequence of str, optional
        Transfer function of each layer (``len(layer_sizes) − 1`` names); default ``tansig``
        for hidden layers and ``purelin`` for the output, as ``fitnet``.
    seed : int, optional
        Seed of the initial weights (NumPy generator). ``None``: fresh randomness.
    init : {"nguyen-widrow", "random"}
        Initialisation (MATLAB ``initnw`` or ``rands``).
    input_processing, output_processing : sequence of str
        Processing functions fitted by :meth:`configure` (default
        ``("removeconstantrows", "mapminmax")``); ``()`` for none.

    Notes
    -----
    Before :meth:`configure` the processing chains are identities and the weights are
    initialised for inputs in ``[−1, 1]``.
    """

    def __init__(
        self,
        layer_sizes: Sequence[int] = (3, 7, 1),
        transfer: Sequence[str] | None = None,
        *,
        seed: int | None = None,
        init: str = "nguyen-widrow",
        input_processing: Sequence[str] = DEFAULT_PROCESSING,
        output_processing: Sequence[str] = DEFAULT_PROCESSING,
    ) -> None:
        sizes = _check_sizes(layer_sizes)
        n_layers = len(sizes) - 1
        if transfer is None:
            transfer = ["tansig"] * (n_layers - 1) + ["purelin"]
        if isinstance(transfer, str):
            transfer = [transfer]
        transfer = list(transfer)
        if len(transfer) != n_layers:
            raise ValueError(
                f"transfer: got {len(transfer)} names {transfer!r}; expected {n_layers} "
                f"(one per layer of {list(sizes)})"
            )
        self._tf: list[TransferFunction] = [get_transfer(t) for t in transfer]
        if init not in ("nguyen-widrow", "random"):
            raise ValueError(f"init: got {init!r}; expected 'nguyen-widrow' or 'random'")
        for name, chain in (
            ("input_processing", input_processing),
            ("output_processing", output_processing),
        ):
            for step in chain:
                if step not in ("removeconstantrows", "mapminmax"):
                    raise ValueError(
                        f"{name}: got {step!r}; expected 'removeconstantrows' or 'mapminmax'"
                    )
        self.layer_sizes: tuple[int, ...] = sizes
        self.seed = seed
        self.init_method = init
        self.input_process_fcns: tuple[str, ...] = tuple(input_processing)
        self.output_process_fcns: tuple[str, ...] = tuple(output_processing)
        self.input_chain = ProcessChain.identity(sizes[0])
        self.output_chain = ProcessChain.identity(sizes[-1])
        self.configured = False
        self.training_record: Any = None
        self._input_range = np.tile([-1.0, 1.0], (sizes[0], 1))
        self.sizes: tuple[int, ...] = sizes
        self.params = np.zeros(_n_params(sizes))
        self.init_weights()

    # ------------------------------------------------------------------ structure
    @property
    def transfer(self) -> list[str]:
        """Names of the layers' transfer functions."""
        return [tf.name for tf in self._tf]

    @property
    def n_layers(self) -> int:
        """Number of weight layers (hidden + output)."""
        return len(self._tf)

    @property
    def n_params(self) -> int:
        """Number of weights and biases."""
        return int(self.params.size)

    @property
    def n_inputs(self) -> int:
        """Number of raw inputs."""
        return self.layer_sizes[0]

    @property
    def n_outputs(self) -> int:
        """Number of raw outputs."""
        return self.layer_sizes[-1]

    def _layout(self) -> list[tuple[int, int, int, int]]:
        """Per layer: (bias offset, weight offset, n_out, n_in) in :attr:`params`."""
        return parameter_layout(self.sizes)

    def unpack(self, theta: np.ndarray | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Views ``(W_l (out, in), b_l (out,))`` into ``theta`` (default :attr:`params`)."""
        theta = self.params if theta is None else theta
        wts, bs = layers.split(self.sizes, theta[None])
        return [w[0].T for w in wts], [b[0] for b in bs]

    @property
    def weights(self) -> list[np.ndarray]:
        """Weight matrices ``W_l`` (views of :attr:`params`), shape ``(out, in)``."""
        return self.unpack()[0]

    @property
    def biases(self) -> list[np.ndarray]:
        """Bias vectors ``b_l`` (views of :attr:`params`)."""
        return self.unpack()[1]

    def get_params(self) -> np.ndarray:
        """Copy of the flat parameter vector (MATLAB ``getwb``)."""
        return self.params.copy()

    def set_params(self, theta: np.ndarray) -> None:
        """Set the flat parameter vector (MATLAB ``setwb``)."""
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.size != self.n_params:
            raise ValueError(
                f"params: got {theta.size} values; this {list(self.sizes)} network has "
                f"{self.n_params}"
            )
        self.params[:] = theta

    def copy(self) -> MLP:
        """Deep copy."""
        return _copy.deepcopy(self)

    # ------------------------------------------------------------------ set-up
    def init_weights(self, seed: int | np.random.Generator | None = None) -> None:
        """(Re)initialise the weights (MATLAB ``init``), seeded by ``seed`` or :attr:`seed`."""
        rng = np.random.default_rng(self.seed if seed is None else seed)
        layers = initialize_layers(
            self.sizes, self.transfer, self._input_range, rng, self.init_method
        )
        ws, bs = self.unpack()
        for (w, b), wv, bv in zip(layers, ws, bs, strict=True):
            wv[...] = w
            bv[...] = b

    def configure(self, X: np.ndarray, Y: np.ndarray) -> MLP:
        """Fit the processing on ``X, Y`` and initialise the weights (MATLAB ``configure``).

        Parameters
        ----------
        X : ndarray, shape (P, n_in)
            Inputs in original units.
        Y : ndarray, shape (P, n_out)
            Targets in original units.

        Returns
        -------
        MLP
            ``self``.
        """
        X, Y = self._check_xy(X, Y)
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
            raise ValueError("X, Y: contain NaN or inf; expected finite training data")
        self.input_chain = ProcessChain.fit(X, self.input_process_fcns)
        self.output_chain = ProcessChain.fit(Y, self.output_process_fcns)
        if self.input_chain.yrows == 0:
            raise ValueError("X: every input is constant; nothing for the network to learn from")
        if self.output_chain.yrows == 0:
            raise ValueError("Y: every target is constant; there is nothing to fit")
        xp = self.input_chain.apply(X)
        self._input_range = np.stack([xp.min(axis=0), xp.max(axis=0)], axis=1)
        self.sizes = (self.input_chain.yrows, *self.layer_sizes[1:-1], self.output_chain.yrows)
        self.params = np.zeros(_n_params(self.sizes))
        self.configured = True
        self.init_weights()
        return self

    # ------------------------------------------------------------------ evaluation
    def _check_x(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.n_inputs:
            raise ValueError(
                f"X: got shape {X.shape}; expected (P, {self.n_inputs}) (samples as rows)"
            )
        return X

    def _check_xy(self, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = self._check_x(X)
        Y = np.asarray(Y, dtype=float)
        if Y.ndim == 1 and self.n_outputs == 1:
            Y = Y[:, None]
        if Y.ndim != 2 or Y.shape != (X.shape[0], self.n_outputs):
            raise ValueError(
                f"Y: got shape {Y.shape}; expected ({X.shape[0]}, {self.n_outputs}) to match X"
            )
        return X, Y

    def process_inputs(self, X: np.ndarray) -> np.ndarray:
        """Apply the input processing: raw ``(P, n_in)`` → processed ``(P, sizes[0])``."""
        return self.input_chain.apply(self._check_x(X))

    def process_targets(self, Y: np.ndarray) -> np.ndarray:
        """Apply the output processing to targets: raw → processed (normalised) units."""
        Y = np.asarray(Y, dtype=float)
        if Y.ndim == 1 and self.n_outputs == 1:
            Y = Y[:, None]
        return self.output_chain.apply(Y)

    def output_scale(self, normalization: str = "none") -> np.ndarray:
        """Factor turning processed-output errors into performance units, per processed output.

        ``"none"`` (MATLAB's default): ``d(raw)/d(processed) = 1/gain`` so errors are in original
        target units; ``"standard"``: ones (errors of the ``[−1, 1]``-normalised outputs).
        """
        if normalization not in _NORMALIZATIONS:
            raise ValueError(
                f"normalization: got {normalization!r}; expected one of {_NORMALIZATIONS}"
            )
        if normalization == "standard":
            return np.ones(self.sizes[-1])
        return self.output_chain.reverse_gain()

    def _forward(
        self,
        xp: np.ndarray,
        theta: np.ndarray | None = None,
        buffers: _ForwardBuffers | None = None,
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Net inputs ``n_l`` and outputs ``a_0 = xp, a_1, ..., a_L``.

        With ``buffers`` (from :meth:`_forward_buffers`, for at least ``len(xp)`` rows) the
        layers are written into those preallocated arrays and the returned arrays are views of
        them, valid until the next pass with the same buffers; the outputs are bit-identical to
        the allocating pass (see :class:`_ForwardBuffers` for the net inputs of ``tansig``
        layers).
        """
        if buffers is not None:
            return buffers.forward(self, xp, theta)
        theta = self.params if theta is None else theta
        ns, acts = layers.forward(self.sizes, self._tf, theta[None], xp[None])
        return [n[0] for n in ns], [a[0] for a in acts]

    def _forward_buffers(self, rows: int) -> _ForwardBuffers:
        """Preallocated layer arrays for forward passes of up to ``rows`` samples."""
        return _ForwardBuffers(self, rows)

    def forward_normalized(self, xp: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """Network output for processed inputs ``xp (P, sizes[0])`` in processed output units."""
        xp = np.asarray(xp, dtype=float)
        if xp.ndim != 2 or xp.shape[1] != self.sizes[0]:
            raise ValueError(f"xp: got shape {xp.shape}; expected (P, {self.sizes[0]})")
        return self._forward(xp, theta)[1][-1]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Outputs in ORIGINAL units for inputs in original units.

        Parameters
        ----------
        X : ndarray, shape (P, n_in) or (n_in,)

        Returns
        -------
        ndarray, shape (P, n_out) or (n_out,)
        """
        X = np.asarray(X, dtype=float)
        single = X.ndim == 1
        if single:
            X = X[None, :]
        y = self.output_chain.reverse(self.forward_normalized(self.process_inputs(X)))
        return y[0] if single else y

    def performance(self, X: np.ndarray, Y: np.ndarray, normalization: str = "none") -> float:
        """Mean squared error over all (sample, processed output) pairs.

        ``normalization="none"`` measures errors in original target units (MATLAB's default
        ``mse``); ``"standard"`` on the normalised outputs.
        """
        X, Y = self._check_xy(X, Y)
        scale = self.output_scale(normalization)
        e = (self.process_targets(Y) - self.forward_normalized(self.process_inputs(X))) * scale
        return float(np.mean(e * e))

    # ------------------------------------------------------------------ derivatives
    def _jacobian_processed(
        self,
        xp: np.ndarray,
        theta: np.ndarray | None = None,
        scale: np.ndarray | None = None,
        out: np.ndarray | None = None,
        forward: tuple[list[np.ndarray], list[np.ndarray]] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Jacobian of ``scale·y`` w.r.t. ``theta`` and the outputs ``y`` (processed units).

        ``forward``: the result of :meth:`_forward` for ``xp`` at ``theta`` when the caller
        already has it (it is then not recomputed).
        """
        theta = self.params if theta is None else theta
        passes = None
        if forward is not None:
            passes = ([n[None] for n in forward[0]], [a[None] for a in forward[1]])
        rows = xp.shape[0] * self.sizes[-1]
        jac = np.empty((rows, self.n_params)) if out is None else out
        _, y = layers.jacobian(
            self.sizes, self._tf, theta[None], xp[None], scale, jac[None], passes
        )
        return jac, y[0]

    def jacobian(self, X: np.ndarray, *, processed: bool = False) -> np.ndarray:
        """Analytic Jacobian of the processed (normalised) outputs w.r.t. all parameters.

        Parameters
        ----------
        X : ndarray, shape (P, n_in)
            Inputs in original units (or processed inputs when ``processed=True``).

        Returns
        -------
        ndarray, shape (P·M, n_params)
            Row ``p·M + m`` holds ``∂y_{p,m}/∂θ`` (M = processed outputs), columns in
            :attr:`params` order.
        """
        xp = np.asarray(X, dtype=float) if processed else self.process_inputs(X)
        return self._jacobian_processed(xp)[0]

    def _gradient_processed(
        self, xp: np.ndarray, tp: np.ndarray, scale: np.ndarray, theta: np.ndarray | None = None
    ) -> tuple[float, np.ndarray]:
        """Per-output SSE of ``tp − y`` and ``∂SSE/∂θ`` of the residuals ``scale·(tp − y)``."""
        theta = self.params if theta is None else theta
        ws, _ = self.unpack(theta)
        ns, acts = self._forward(xp, theta)
        r = (tp - acts[-1]) * scale
        grad = np.empty(self.n_params)
        delta = (-2.0 * r * scale) * self._tf[-1].derivative(ns[-1], acts[-1])
        layout = self._layout()
        for l_idx in range(self.n_layers - 1, -1, -1):
            ob, ow, n_out, n_in = layout[l_idx]
            grad[ob : ob + n_out] = delta.sum(axis=0)
            grad[ow : ow + n_out * n_in] = (acts[l_idx].T @ delta).ravel()
            if l_idx > 0:
                delta = (delta @ ws[l_idx]) * self._tf[l_idx - 1].derivative(
                    ns[l_idx - 1], acts[l_idx]
                )
        e = tp - acts[-1]
        return np.einsum("pm,pm->m", e, e), grad

    def gradient(self, X: np.ndarray, Y: np.ndarray, normalization: str = "none") -> np.ndarray:
        """Gradient of :meth:`performance` (MSE) w.r.t. :attr:`params` by back-propagation."""
        X, Y = self._check_xy(X, Y)
        scale = self.output_scale(normalization)
        xp, tp = self.process_inputs(X), self.process_targets(Y)
        _, g = self._gradient_processed(xp, tp, scale)
        return g / tp.size

    def hessian(self, X: np.ndarray, Y: np.ndarray, normalization: str = "none") -> np.ndarray:
        """Hessian of the MSE: central differences of the analytic gradient, symmetrised.

        Costs ``2·n_params`` back-propagations; relative accuracy about 1e-10.
        """
        X, Y = self._check_xy(X, Y)
        scale = self.output_scale(normalization)
        xp, tp = self.process_inputs(X), self.process_targets(Y)
        return _fd_hessian(self, xp, tp, scale, self.params) / tp.size

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_weights(
        cls,
        weights: Sequence[np.ndarray],
        biases: Sequence[np.ndarray],
        transfer: Sequence[str],
        *,
        input_settings: Any = None,
        output_settings: Any = None,
    ) -> MLP:
        """Build a configured network from explicit weight matrices ``W_l (out, in)`` and biases.

        ``input_settings``/``output_settings``: ``None`` (no processing), a :class:`MapMinMax`,
        a :class:`~agvtrack.nn.preprocessing.ProcessChain`, a dict with ``xmin``/``xmax``
        (and optionally ``ymin``/``ymax``) describing MATLAB ``mapminmax`` settings, or a list of
        such steps.
        """
        ws = [np.atleast_2d(np.asarray(w, dtype=float)) for w in weights]
        bs = [np.asarray(b, dtype=float).reshape(-1) for b in biases]
        if len(ws) != len(bs) or not ws:
            raise ValueError(f"weights/biases: got {len(ws)} and {len(bs)}; expected equal, >= 1")
        sizes = [ws[0].shape[1]]
        for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
            if w.shape[1] != sizes[-1] or b.size != w.shape[0]:
                raise ValueError(
                    f"layer {i + 1}: weights {w.shape} and bias ({b.size},) do not chain with "
                    f"{sizes[-1]} inputs; expected weights ({b.size}, {sizes[-1]})"
                )
            sizes.append(w.shape[0])
        in_chain = _settings_to_chain(input_settings, sizes[0], "input_settings")
        out_chain = _settings_to_chain(output_settings, sizes[-1], "output_settings")
        raw = [in_chain.xrows, *sizes[1:-1], out_chain.xrows]
        net = cls(
            raw,
            transfer,
            seed=0,
            input_processing=in_chain.names,
            output_processing=out_chain.names,
        )
        net.input_chain, net.output_chain = in_chain, out_chain
        net.sizes = tuple(sizes)
        net.params = np.zeros(_n_params(sizes))
        net._input_range = np.tile([-1.0, 1.0], (sizes[0], 1))
        net.configured = True
        wv, bv = net.unpack()
        for w, b, w_dst, b_dst in zip(ws, bs, wv, bv, strict=True):
            w_dst[...] = w
            b_dst[...] = b
        return net

    @classmethod
    def from_matlab(
        cls,
        IW: np.ndarray,
        b1: np.ndarray,
        LW: np.ndarray,
        b2: np.ndarray,
        transfer: Sequence[str] = ("tansig", "purelin"),
        input_settings: Any = None,
        output_settings: Any = None,
    ) -> MLP:
        """Two-layer network from MATLAB's ``IW{1,1}``, ``b{1}``, ``LW{2,1}`` and ``b{2}``.

        Parameters
        ----------
        IW : ndarray, shape (H, R)
        b1 : ndarray, shape (H,)
        LW : ndarray, shape (M, H); a flat length-H vector is accepted for M = 1
        b2 : ndarray, shape (M,)
        transfer : (str, str)
            Hidden and output transfer functions.
        input_settings, output_settings
            MATLAB ``processSettings`` (see :meth:`from_weights`); ``None`` means the weights
            act on raw inputs/outputs.
        """
        iw = np.atleast_2d(np.asarray(IW, dtype=float))
        lw = np.asarray(LW, dtype=float)
        if lw.ndim == 1 or (lw.ndim == 2 and lw.shape[1] != iw.shape[0]):
            lw = lw.reshape(-1, iw.shape[0])
        return cls.from_weights(
            [iw, lw],
            [b1, b2],
            transfer,
            input_settings=input_settings,
            output_settings=output_settings,
        )

    # ------------------------------------------------------------------ persistence
    def to_dict(self, include_record: bool = True) -> dict[str, Any]:
        """JSON-ready description (the payload of :meth:`save`)."""
        rec = None
        if include_record and self.training_record is not None:
            rec = self.training_record.to_dict()
        return {
            "layer_sizes": list(self.layer_sizes),
            "sizes": list(self.sizes),
            "transfer": self.transfer,
            "parameter_order": PARAMETER_ORDER,
            "n_params": self.n_params,
            "weights": self.params.tolist(),
            "seed": self.seed,
            "init": self.init_method,
            "configured": self.configured,
            "input_range": self._input_range.tolist(),
            "input_processing": {
                "functions": list(self.input_process_fcns),
                "settings": self.input_chain.to_dict(),
            },
            "output_processing": {
                "functions": list(self.output_process_fcns),
                "settings": self.output_chain.to_dict(),
            },
            "training_record": rec,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "model") -> MLP:
        """Inverse of :meth:`to_dict`; raises :class:`ModelFileError` on any inconsistency."""
        try:
            return cls._from_dict(d)
        except ModelFileError:
            raise
        except KeyError as exc:
            raise ModelFileError(f"{source}: missing field {exc.args[0]!r}") from None
        except (TypeError, ValueError, AttributeError, IndexError, OverflowError) as exc:
            raise ModelFileError(f"{source}: {exc}") from None

    @classmethod
    def _from_dict(cls, d: dict[str, Any]) -> MLP:
        layer_sizes = _check_sizes(d["layer_sizes"])
        sizes = _check_sizes(d["sizes"])
        transfer = d["transfer"]
        if not isinstance(transfer, list) or len(transfer) != len(sizes) - 1:
            raise ValueError(
                f"transfer: got {transfer!r}; expected a list of {len(sizes) - 1} names"
            )
        for t in transfer:
            get_transfer(t)
        if d.get("parameter_order", PARAMETER_ORDER) != PARAMETER_ORDER:
            raise ValueError(
                f"parameter_order: got {d['parameter_order']!r}; expected {PARAMETER_ORDER!r}"
            )
        raw_weights = d["weights"]
        if not isinstance(raw_weights, list) or not all(
            isinstance(w, int | float) and not isinstance(w, bool) for w in raw_weights
        ):
            raise ValueError("weights: expected a list of numbers (null or text found)")
        weights = np.asarray(raw_weights, dtype=float).reshape(-1)
        expected = _n_params(sizes)
        if weights.size != expected:
            raise ValueError(
                f"weights: got {weights.size} numbers; layer sizes {list(sizes)} need {expected}"
            )
        if not np.all(np.isfinite(weights)):
            raise ValueError("weights: contain NaN or inf")
        ip, op = d["input_processing"], d["output_processing"]
        seed = d.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ValueError(f"seed: got {seed!r}; expected an integer or null")
        net = cls(
            layer_sizes,
            transfer,
            seed=d.get("seed"),
            init=d.get("init", "nguyen-widrow"),
            input_processing=ip["functions"],
            output_processing=op["functions"],
        )
        net.input_chain = ProcessChain.from_dict(ip["settings"], "input_processing.settings")
        net.output_chain = ProcessChain.from_dict(op["settings"], "output_processing.settings")
        for name, chain, raw, proc in (
            ("input", net.input_chain, layer_sizes[0], sizes[0]),
            ("output", net.output_chain, layer_sizes[-1], sizes[-1]),
        ):
            if chain.xrows != raw or chain.yrows != proc:
                raise ValueError(
                    f"{name}_processing: maps {chain.xrows} → {chain.yrows} features; the layer "
                    f"sizes need {raw} → {proc}"
                )
        if tuple(layer_sizes[1:-1]) != tuple(sizes[1:-1]):
            raise ValueError(f"sizes: hidden sizes {sizes} differ from layer_sizes {layer_sizes}")
        net.sizes = sizes
        net.params = weights.copy()
        configured = d.get("configured", True)
        if not isinstance(configured, bool):
            raise ValueError(f"configured: got {configured!r}; expected true or false")
        net.configured = configured
        input_range = d.get("input_range", [[-1.0, 1.0]] * sizes[0])
        try:
            net._input_range = np.asarray(input_range, dtype=float)
        except (TypeError, ValueError):
            net._input_range = np.full(0, np.nan)
        if net._input_range.shape != (sizes[0], 2) or not np.all(np.isfinite(net._input_range)):
            raise ValueError(
                f"input_range: got {input_range!r}; expected {sizes[0]} finite [min, max] pairs"
            )
        if d.get("training_record") is not None:
            from agvtrack.nn.record import TrainingRecord

            net.training_record = TrainingRecord.from_dict(d["training_record"])
        return net

    def save(self, path: str | os.PathLike[str], include_record: bool = True) -> None:
        """Write the network as versioned JSON (kind ``"mlp"``) atomically."""
        write_json(path, self.to_dict(include_record), kind="mlp")

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, field: str = "file") -> MLP:
        """Read a network written by :meth:`save`.

        ``field`` names the input in the error if parsing the file would not fit in memory.

        Raises
        ------
        ModelFileError
            Missing/invalid file, wrong kind or schema version, weight count not matching the
            layer sizes, unknown transfer function, inconsistent processing settings.
        ConfigError
            A file whose parsing would exceed :func:`agvtrack._validate.memory_limit`.
        """
        try:
            document = read_json(path, kind="mlp", field=field)
        except IsADirectoryError:
            raise ModelFileError(f"{path}: is a folder; expected a network JSON file") from None
        except OSError as exc:
            raise ModelFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
        return cls.from_dict(document, source=str(path))

    def __repr__(self) -> str:
        return (
            f"MLP(layer_sizes={list(self.layer_sizes)}, transfer={self.transfer}, "
            f"n_params={self.n_params}, configured={self.configured})"
        )


class _ForwardBuffers:
    """Preallocated layer arrays for repeated forward passes of one network (training).

    Training evaluates the same samples many times; writing each layer into arrays allocated
    once avoids the allocation (and first-touch page faults) of every pass and keeps the working
    set small. The bias of a narrow layer is added through a ``(rows/k, k·n_out)`` view with the
    bias tiled ``k`` times: the same additions as broadcasting ``n += b`` over ``(rows, n_out)``,
    with long inner loops instead of one of length ``n_out`` per sample. The values are
    bit-identical to :meth:`MLP._forward` without buffers.

    A ``tansig`` layer is evaluated in place: its returned net input ``ns[l]`` is the same array
    as its output ``acts[l + 1]`` (the derivative ``1 − a²`` only needs the output). Use the
    result for outputs and derivatives, not for the net inputs of such a layer.

    Parameters
    ----------
    net : MLP
        The network (its :attr:`MLP.sizes` and transfer functions are fixed here).
    rows : int
        Maximum number of samples of a pass.
    """

    _TILE = 64  # minimum inner-loop length of the bias addition

    def __init__(self, net: MLP, rows: int) -> None:
        self.rows = int(rows)
        self.sizes = tuple(net.sizes)
        self.n = [np.empty((1, self.rows, s)) for s in self.sizes[1:]]
        self.tiles = [np.empty((max(1, self._TILE // s), s)) for s in self.sizes[1:]]

    def forward(
        self, net: MLP, xp: np.ndarray, theta: np.ndarray | None
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """:meth:`MLP._forward` of ``xp`` (C-contiguous rows) into the buffers."""
        p = xp.shape[0]
        if p > self.rows or tuple(net.sizes) != self.sizes:
            raise ValueError(
                f"xp: got {p} rows for sizes {list(net.sizes)}; these buffers are for at most "
                f"{self.rows} rows of sizes {list(self.sizes)}"
            )
        theta = net.params if theta is None else theta
        out = [n[:, :p] for n in self.n]
        ns, acts = layers.forward(net.sizes, net._tf, theta[None], xp[None], out, self.tiles)
        return [n[0] for n in ns], [a[0] for a in acts]


def _settings_to_chain(settings: Any, rows: int, field: str) -> ProcessChain:
    if settings is None:
        return ProcessChain.identity(rows)
    if isinstance(settings, ProcessChain):
        steps = settings.steps
    elif isinstance(settings, MapMinMax | RemoveConstantRows):
        steps = [settings]
    elif isinstance(settings, dict):
        steps = [_step_from_dict(settings, field)]
    elif isinstance(settings, list | tuple):
        steps = [
            s if isinstance(s, MapMinMax | RemoveConstantRows) else _step_from_dict(s, field)
            for s in settings
        ]
    else:
        raise TypeError(f"{field}: got {type(settings).__name__}; expected mapminmax settings")
    if not steps:
        return ProcessChain.identity(rows)
    chain = ProcessChain(steps, steps[0].xrows)
    if chain.yrows != rows:
        raise ValueError(
            f"{field}: the settings give {chain.yrows} features; the weights need {rows}"
        )
    return chain


def _step_from_dict(d: dict[str, Any], field: str) -> MapMinMax | RemoveConstantRows:
    name = d.get("name", "mapminmax")
    if name == "mapminmax":
        return MapMinMax.from_dict(d)
    if name == "removeconstantrows":
        return RemoveConstantRows.from_dict(d)
    raise ValueError(f"{field}: got processing {name!r}; expected mapminmax or removeconstantrows")


def _fd_hessian(
    net: MLP, xp: np.ndarray, tp: np.ndarray, scale: np.ndarray, theta: np.ndarray
) -> np.ndarray:
    """Hessian of the SSE by central differences of the analytic gradient."""
    n = theta.size
    h_mat = np.empty((n, n))
    steps = np.finfo(float).eps ** (1.0 / 3.0) * np.maximum(1.0, np.abs(theta))
    work = theta.copy()
    for i in range(n):
        work[i] = theta[i] + steps[i]
        _, g_plus = net._gradient_processed(xp, tp, scale, work)
        work[i] = theta[i] - steps[i]
        _, g_minus = net._gradient_processed(xp, tp, scale, work)
        work[i] = theta[i]
        h_mat[:, i] = (g_plus - g_minus) / (2.0 * steps[i])
    return 0.5 * (h_mat + h_mat.T)
