"""A position-aware neural tracker: model-based feed-forward plus a learned feedback correction.

The voltages are the sum of two terms, in the mixer coordinates ``u_s = (E_R + E_L)/2`` and
``u_d = (E_R − E_L)/2``::

    E = E_ff(v_d, ω_d, v̇_d, ω̇_d) + 10 V · mix(MLP(φ))

**Feed-forward** ``E_ff``: the voltages that hold the reference's velocities on the nominal
plant, by the inverse dynamics of :mod:`agvtrack.control.kanayama`'s computed torque evaluated at
the reference velocities ``q_d = [v_d, ω_d]``::

    τ_ff = B̄⁻¹ [ M̄ q̇_d + C̄(q_d) q_d + F̄ q_d ],   E_ff = motor⁻¹(τ_ff at the wheel speeds of q_d)

On the nominal plant started on the reference with ``q = q_d`` this term alone tracks the
reference exactly (up to the zero-order hold of ``v̇_d, ω̇_d``).

**Feedback** ``MLP(φ)``: a small tansig/purelin network on inputs that mean the same thing on
every reference (no absolute position, no time)::

    φ = [e1/0.1 m, e2/0.1 m, sin e3/0.2, (1 − cos e3)/0.02, v_d/0.5 m/s, ω_d/1 rad/s,
         (v − v_d)/0.1 m/s, (ω − ω_d)/0.5 rad/s]

with the robot-frame errors ``e1`` (along-track), ``e2`` (cross-track), ``e3 = wrap(θ_d − θ)``
of :func:`agvtrack.metrics.robot_frame_errors`. The network has no memory, so there is no
integrator to wind up at the voltage limit.

The network's weights may differ per batch member (shape ``(B, n_params)``): one batched
simulation then evaluates many candidate weight vectors at once, which is how the closed-loop
training of :mod:`agvtrack.experiments.tracker` computes its finite-difference Jacobian.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control.base import (
    Controller,
    NNTrackerLaw,
    Observation,
    check_sample_time,
    check_voltage_limit,
    mix,
)
from agvtrack.errors import ConfigError, ModelFileError
from agvtrack.metrics import robot_frame_errors
from agvtrack.nn.batched import unpack_members
from agvtrack.nn.network import MLP
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "FEATURE_SCALES",
    "N_FEATURES",
    "OUTPUT_SCALE",
    "NNTrackerController",
    "feedback_features",
    "feedforward_voltages",
    "load_shipped",
    "make_network",
    "member_layers",
    "network_feedback",
]

#: Divisors of the feedback inputs (see the module docstring), in their order.
FEATURE_SCALES = np.array([0.1, 0.1, 0.2, 0.02, 0.5, 1.0, 0.1, 0.5])
N_FEATURES = FEATURE_SCALES.size
#: Volts per unit of network output.
OUTPUT_SCALE = 10.0
SHIPPED_WEIGHTS = "nn_tracker.json"
WEIGHTS_KIND = "nn_tracker_weights"


def make_network(hidden: int = 8, seed: int | None = 0) -> MLP:
    """The feedback network ``N_FEATURES → hidden (tansig) → 2 (purelin)``, no processing.

    Inputs and outputs are scaled by the fixed :data:`FEATURE_SCALES` and :data:`OUTPUT_SCALE`
    instead of fitted ``mapminmax`` settings, so the same weights mean the same law on any data.
    """
    return feedback_network(N_FEATURES, hidden, seed)


def feedback_network(
    n_inputs: int, hidden: int, seed: int | None, field: str = "tracker.hidden"
) -> MLP:
    """``n_inputs → hidden (tansig) → 2 (purelin)`` without input or output processing: the
    shape of both learned trackers' networks and of the adaptive tracker's correction
    (``hidden`` checked as ``field``)."""
    if isinstance(hidden, bool) or not isinstance(hidden, int | np.integer) or hidden < 1:
        raise ConfigError(field, hidden, "an integer >= 1")
    return MLP(
        (n_inputs, int(hidden), 2),
        ("tansig", "purelin"),
        seed=seed,
        input_processing=(),
        output_processing=(),
    )


def check_tracker_network(net: MLP, n_features: int) -> None:
    """Refuse a learned tracker's network unless it is ``n_features → H → 2``.

    Raises
    ------
    ConfigError
        Naming ``controller.net``.
    """
    if not isinstance(net, MLP) or net.layer_sizes[0] != n_features or net.n_layers != 2:
        raise ConfigError(
            "controller.net", repr(net), f"an MLP ({n_features}, H, 2) from make_network()"
        )
    if net.layer_sizes[-1] != 2:
        raise ConfigError("controller.net", repr(net), "a network with 2 outputs")


def member_parameters(theta: ArrayLike, n_params: int, what: str) -> np.ndarray:
    """A learned tracker's parameter vector(s) as a ``(B, n_params)`` copy (``B = 1`` for one).

    Parameters
    ----------
    theta : array_like, shape (n_params,) or (B, n_params)
        One vector, or one per batch member.
    n_params : int
        Length of a vector.
    what : str
        What the entries are, for the error (``"weights"``, ``"parameters"``).

    Raises
    ------
    ConfigError
        Naming ``controller.theta`` for another shape or a non-finite entry.
    """
    arr = np.asarray(theta, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != n_params or not np.all(np.isfinite(arr)):
        raise ConfigError(
            "controller.theta",
            f"array of shape {np.shape(theta)}",
            f"finite {what} of shape ({n_params},) or (B, {n_params})",
        )
    return arr.copy()


def check_member_count(batch_size: int, vectors: int, what: str) -> int:
    """The batch size ``B`` of a learned tracker's reset, checked against its ``vectors``.

    Parameters
    ----------
    batch_size : int
        Members of the batch (>= 1).
    vectors : int
        Rows of the tracker's ``theta``: 1 (shared) or ``B``.
    what : str
        What a row is, for the error (``"weight vectors"``).

    Raises
    ------
    ConfigError
        Naming ``batch_size``, or ``controller.theta`` for another number of rows.
    """
    if int(batch_size) != batch_size or batch_size < 1:
        raise ConfigError("batch_size", batch_size, "an integer >= 1")
    b = int(batch_size)
    if vectors not in (1, b):
        raise ConfigError(
            "controller.theta", f"{vectors} {what}", f"1 or one per batch member ({b})"
        )
    return b


def feedforward_matrices(vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(M̄, F̄, B̄⁻¹)`` of ``vehicle``: what :func:`feedforward_voltages` needs besides the
    reference (they do not depend on the state, so a controller makes them once)."""
    return (
        vehicle.mass_matrix(),
        vehicle.friction_matrix(),
        np.linalg.inv(vehicle.input_matrix()),
    )


def feedback_features(state: np.ndarray, reference: Any) -> np.ndarray:
    """Scaled feedback inputs φ, shape ``(B, N_FEATURES)``.

    Parameters
    ----------
    state : ndarray, shape (B, n)
        Measured ``[x, y, θ, v, ω, ...]`` [m, m, rad, m/s, rad/s].
    reference : ReferenceSample
        Reference at this time (fields broadcast against ``(B,)``).
    """
    x, y, th, v, w = (state[:, i] for i in range(5))
    e1, e2, e3 = robot_frame_errors(reference.x, reference.y, reference.theta, x, y, th)
    vd = np.broadcast_to(reference.v, e1.shape)
    wd = np.broadcast_to(reference.omega, e1.shape)
    raw = np.stack((e1, e2, np.sin(e3), 1.0 - np.cos(e3), vd, wd, v - vd, w - wd), axis=-1)
    return raw / FEATURE_SCALES


def feedforward_voltages(
    vehicle: Vehicle,
    reference: Any,
    batch_size: int,
    matrices: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Voltages ``[E_R, E_L]`` [V], shape ``(B, 2)``, that hold ``v_d, ω_d`` on ``vehicle``.

    Inverse dynamics at the reference velocities (see the module docstring). ``matrices`` are
    ``(M̄, F̄, B̄⁻¹)`` when the caller has them already (they do not depend on the state).
    """
    mass, friction, input_inverse = feedforward_matrices(vehicle) if matrices is None else matrices
    q = np.zeros((batch_size, vehicle.n_states))
    q[:, 3] = reference.v
    q[:, 4] = reference.omega
    dq = np.empty((batch_size, 2))
    dq[:, 0] = reference.dv
    dq[:, 1] = reference.domega
    qd = q[:, 3:5]
    generalized = (
        np.einsum("...ij,...j->...i", mass, dq)
        + np.einsum("...ij,...j->...i", vehicle.coriolis_matrix(q), qd)
        + np.einsum("...ij,...j->...i", friction, qd)
    )
    torques = np.einsum("...ij,...j->...i", input_inverse, generalized)
    return np.asarray(vehicle.voltages_for_torques(q, torques), dtype=float)


def member_layers(
    net: MLP, theta: np.ndarray, order: Literal["C", "K"] = "C"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every member's two layers of an ``I → H (tanh) → 2`` network, stacked (copies).

    Parameters
    ----------
    net : MLP
        The structure (its own weights are ignored).
    theta : ndarray, shape (B, net.n_params)
        One weight vector per member (MATLAB ``getwb`` order).
    order : {"C", "K"}
        Memory layout of the copies, which fixes the order in which :func:`network_feedback`
        sums each row (and so the last bits of a tracker's trajectories): ``"C"`` contiguous
        rows, ``"K"`` the column-major layout of each member's matrices in ``theta``. Either
        is the same for every member and every batch size.

    Returns
    -------
    tuple of ndarray
        ``W1 (B, H, I)``, ``b1 (B, H)``, ``W2 (B, 2, H)``, ``b2 (B, 2)``.
    """
    (w1, w2), (b1, b2) = unpack_members(net, theta)
    return tuple(a.copy(order=order) for a in (w1, b1, w2, b2))  # type: ignore[return-value]


def network_feedback(layers: tuple[np.ndarray, ...], features: np.ndarray) -> np.ndarray:
    """The network correction ``[Δu_s, Δu_d]`` [V], shape ``(B, 2)``, of both neural trackers.

    ``OUTPUT_SCALE · (W2 tanh(W1 φ + b1) + b2)`` per member, for the layers of
    :func:`member_layers` and scaled inputs ``features`` of shape ``(B, I)``.
    """
    w1, b1, w2, b2 = layers
    # Explicit products and sums rather than a matrix product: BLAS may sum a row in an
    # order that depends on the batch size, and a member's output must not.
    hidden = np.tanh(np.sum(w1 * features[:, None, :], axis=-1) + b1)
    return OUTPUT_SCALE * (np.sum(w2 * hidden[:, None, :], axis=-1) + b2)


class NNTrackerController(Controller):
    """Feed-forward on the nominal model plus an MLP feedback correction (batch-first).

    Parameters
    ----------
    net : MLP
        Feedback network ``N_FEATURES → H → 2`` (see :func:`make_network`).
    vehicle_params : VehicleParams or Vehicle, optional
        Model of the feed-forward (defaults: Tables 1 and 2); the simulated plant may differ.
    theta : array_like, shape (n_params,) or (B, n_params), optional
        Weight vector(s) overriding ``net``'s; one row per batch member for per-member weights.
    sample_time : float
        Sampling period [s].
    voltage_limit : float, optional
        Symmetric output limit [V].
    name : str
        Label in results.
    """

    compiled_law: ClassVar[str | None] = "nn_tracker"

    KERNEL_LAW = "ff-mlp-v1"  # the law agvtrack.sim.neural_kernels compiles; change with step()

    def __init__(
        self,
        net: MLP,
        vehicle_params: VehicleParams | Vehicle | None = None,
        theta: ArrayLike | None = None,
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        name: str = "nn_tracker",
    ) -> None:
        check_tracker_network(net, N_FEATURES)
        if isinstance(vehicle_params, Vehicle):
            self.vehicle = vehicle_params
        elif vehicle_params is None or isinstance(vehicle_params, VehicleParams):
            self.vehicle = Vehicle(vehicle_params)
        else:
            raise ConfigError(
                "controller.vehicle_params", type(vehicle_params).__name__, "VehicleParams"
            )
        self.net = net.copy()
        self.sample_time = check_sample_time(sample_time)
        self.voltage_limit = check_voltage_limit(voltage_limit)
        self.name = name
        self.theta = member_parameters(
            net.get_params() if theta is None else theta, self.net.n_params, "weights"
        )
        self._layers: tuple[np.ndarray, ...] | None = None
        self._batch: int | None = None

    @classmethod
    def from_file(
        cls,
        path: str | Path | None = None,
        vehicle_params: VehicleParams | Vehicle | None = None,
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        name: str = "nn_tracker",
    ) -> NNTrackerController:
        """Load weights written by :func:`agvtrack.experiments.tracker.save_weights`.

        ``path=None`` loads the weights shipped with agvtrack (``agvtrack/data/nn_tracker.json``).
        """
        net, _ = load_weights(path)
        return cls(
            net,
            vehicle_params,
            sample_time=sample_time,
            voltage_limit=voltage_limit,
            name=name,
        )

    def law(self) -> NNTrackerLaw:
        """The controller's law (for the compiled loop): its version (``KERNEL_LAW``), the
        network's sizes and weights, the fixed scales and the model of the feed-forward."""
        return NNTrackerLaw(
            version=getattr(type(self), "KERNEL_LAW", None),
            layer_sizes=tuple(int(n) for n in self.net.sizes),
            weights=self.theta,
            feature_scales=FEATURE_SCALES,
            output_scale=OUTPUT_SCALE,
            voltage_limit=self.voltage_limit,
            model=self.vehicle,
        )

    def reset(self, batch_size: int) -> None:
        b = check_member_count(batch_size, self.theta.shape[0], "weight vectors")
        # the NumPy law's layers and model matrices are made on its first step (a compiled run,
        # which reads law(), needs neither)
        self._layers = None
        self._matrices = None
        self._batch = b

    def _prepare(self) -> None:
        """The NumPy law's per-member layers and model matrices, once per reset."""
        if self._batch is None:
            raise RuntimeError("NNTrackerController used before reset(batch_size)")
        if self._layers is None:
            # one set of layers per member even for shared weights: the same arithmetic (and
            # bits) for a member whether its weights are shared or its own
            theta = np.broadcast_to(self.theta, (self._batch, self.net.n_params))
            self._layers = member_layers(self.net, theta, order="K")
            self._matrices = feedforward_matrices(self.vehicle)

    def feedback(self, features: np.ndarray) -> np.ndarray:
        """Network correction ``[Δu_s, Δu_d]`` [V], shape ``(B, 2)``, for scaled inputs."""
        self._prepare()
        return network_feedback(self._layers, features)

    def step(self, obs: Observation) -> np.ndarray:
        if self._batch is None:
            raise RuntimeError("NNTrackerController.step called before reset(batch_size)")
        if obs.state.shape[0] != self._batch:
            raise ValueError(
                f"obs.state: expected {self._batch} batch members, got shape {obs.state.shape}"
            )
        self._prepare()
        ff = feedforward_voltages(self.vehicle, obs.reference, self._batch, self._matrices)
        correction = self.feedback(feedback_features(obs.state, obs.reference))
        voltages = ff + mix(correction[:, 1], correction[:, 0], "mixer")
        if self.voltage_limit is not None:
            voltages = np.clip(voltages, -self.voltage_limit, self.voltage_limit)
        return voltages

    def config(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": type(self).__name__,
            "layer_sizes": list(self.net.layer_sizes),
            "per_member_weights": int(self.theta.shape[0]),
            "sample_time": self.sample_time,
            "voltage_limit": self.voltage_limit,
        }


def read_weights_file(
    path: str | Path | None, shipped: str, kind: str, what: str
) -> dict[str, Any]:
    """The JSON payload of a weights file: ``path``, or the shipped ``agvtrack/data/shipped``.

    Parameters
    ----------
    path : str or Path or None
        The file; ``None`` for the shipped one.
    shipped : str
        The shipped file's name in ``agvtrack/data``.
    kind : str
        The ``kind`` the file must declare.
    what : str
        What the file is, for the error (``"tracker weights file"``).

    Raises
    ------
    ConfigError
        If ``path`` does not exist; :class:`~agvtrack.errors.ModelFileError` for a bad file.
    """
    from agvtrack.io import read_json

    if path is None:
        with resources.as_file(resources.files("agvtrack") / "data" / shipped) as p:
            return read_json(p, kind=kind)
    if not Path(path).is_file():
        raise ConfigError("controller.path", str(path), f"an existing {what}")
    return read_json(path, kind=kind)


@contextmanager
def weights_file_errors(path: str | Path | None, shipped: str, what: str) -> Iterator[None]:
    """Report a missing or malformed entry of a weights file as that file's error.

    Raises
    ------
    ModelFileError
        ``"PATH: not a WHAT (reason)"`` (``PATH`` the shipped name for ``path=None``) for a
        ``KeyError``, ``TypeError`` or ``ValueError`` inside the block.
    """
    try:
        yield
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path or shipped}: not a {what} ({exc})") from None


def read_network_file(
    path: str | Path | None,
    shipped: str,
    kind: str,
    what: str,
    make: Callable[..., MLP],
) -> tuple[MLP, dict[str, Any]]:
    """A learned tracker's network from its parameter file, and the file's payload.

    Parameters
    ----------
    path, shipped, kind, what
        As for :func:`read_weights_file`.
    make : callable
        ``make(hidden, seed=0)``: the tracker's network of that many hidden neurons.

    Raises
    ------
    ConfigError
        If ``path`` does not exist; :class:`~agvtrack.errors.ModelFileError` for a bad file
        (:func:`weights_file_errors`).
    """
    payload = read_weights_file(path, shipped, kind, what)
    with weights_file_errors(path, shipped, what):
        net = make(int(payload["hidden"]), seed=0)
        net.set_params(np.asarray(payload["theta"], dtype=float))
    return net, payload


def write_network_file(
    path: str | Path, net: MLP, kind: str, provenance: dict[str, Any], **entries: Any
) -> Path:
    """Write a learned tracker's parameter file (atomically), as :func:`read_network_file`
    reads it: the network's ``hidden`` size and weights ``theta``, the tracker's own
    ``entries`` (in their order) and the ``provenance``.

    Returns
    -------
    Path
        The file written.
    """
    from agvtrack.io import write_json

    payload = {
        "hidden": int(net.layer_sizes[1]),
        "theta": net.get_params(),
        **entries,
        "provenance": provenance,
    }
    return write_json(path, payload, kind=kind)


def load_weights(path: str | Path | None = None) -> tuple[MLP, dict[str, Any]]:
    """Read a tracker weights file: the network and its provenance.

    Parameters
    ----------
    path : str or Path, optional
        A JSON file of kind ``nn_tracker_weights``; the shipped file when omitted.

    Raises
    ------
    ConfigError
        If ``path`` does not exist; :class:`~agvtrack.errors.ModelFileError` for a bad file.
    """
    net, payload = read_network_file(
        path, SHIPPED_WEIGHTS, WEIGHTS_KIND, "tracker weights file", make_network
    )
    return net, dict(payload.get("provenance", {}))


def load_shipped() -> tuple[MLP, dict[str, Any]]:
    """The shipped network and its provenance (command, seed, date)."""
    return load_weights(None)
