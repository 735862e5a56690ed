"""Teacher data for the neural controllers (the paper's Figure 5).

The teacher, the tuned FOPID (``FOPIDController.default("paper")``), drives a batch of vehicles
in ONE batched simulation; each member follows its own reference (several circles, a
lemniscate, a sinusoid, a line, a rounded square) from its own initial pose offset, with
measurement noise. For every sample and loop we record the network inputs (the features of
:class:`agvtrack.control.neural.FeatureExtractor`, computed on the same errors the teacher saw)
and the teacher's loop output (the motor voltage the network must reproduce). Some members are
held out as the test set: their own references/offsets and noise realisations are never used
for training or validation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control.base import TwoLoopController
from agvtrack.control.neural import LOOPS, FeatureExtractor, TeacherRecorder
from agvtrack.defaults import SENSOR_NOISE
from agvtrack.sim import simulate
from agvtrack.trajectory import (
    Circle,
    Lemniscate,
    Line,
    Reference,
    ReferenceSample,
    RoundedSquare,
    Sinusoid,
)
from agvtrack.vehicle import Vehicle


def training_references(duration: float) -> list[Reference]:
    """The references of the teacher runs (the paper's circle first)."""
    return [
        Circle(duration=duration),
        Circle(clockwise=False, duration=duration),
        Circle(speed=0.15, period=30.0, duration=duration),
        Circle(speed=0.35, period=60.0, duration=duration),
        Lemniscate(size=2.0, period=60.0, duration=duration),
        Sinusoid(amplitude=0.4, wavelength=3.0, duration=duration),
        Line(speed=0.3, heading=0.5, duration=duration),
        RoundedSquare(side=2.0, corner_radius=0.4, duration=duration),
    ]


class _Held(Reference):
    """A reference that holds its last sample after its own end, for a run of ``duration``."""

    name = "held"

    def __init__(self, reference: Reference, duration: float) -> None:
        self.reference = reference
        self.duration = duration

    def sample(self, t: ArrayLike) -> ReferenceSample:
        return self.reference.sample(np.minimum(t, self.reference.duration))

    @property
    def initial_pose(self) -> tuple[float, float, float]:
        return self.reference.initial_pose

    def _options(self) -> dict[str, Any]:
        return {"reference": self.reference.to_dict(), "duration": self.duration}


@dataclass
class TeacherData:
    """Recorded teacher data.

    Attributes
    ----------
    features, targets, errors : dict of str to ndarray
        Per loop (``"heading"``, ``"speed"``): features ``(B, T, 3)``, teacher outputs ``(B, T)``
        [V] and the loop error ``(B, T)`` [rad or m/s].
    t : ndarray, shape (T,)
        Sample times [s].
    test_members : ndarray of bool, shape (B,)
        Held-out members.
    member_reference : ndarray of int, shape (B,)
        Index of each member's reference in ``references``.
    offsets : ndarray, shape (B, 3)
        Initial pose offsets [m, m, rad].
    references : list of str
        Reference descriptions.
    info : dict
        Settings of the run.
    """

    features: dict[str, np.ndarray]
    targets: dict[str, np.ndarray]
    errors: dict[str, np.ndarray]
    t: np.ndarray
    test_members: np.ndarray
    member_reference: np.ndarray
    offsets: np.ndarray
    references: list[str]
    info: dict[str, Any]

    def arrays(self, loop: str, stride: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flattened ``X (P, 3)``, ``Y (P,)`` and the member-is-test flag ``(P,)`` of a loop."""
        f = self.features[loop][:, ::stride]
        y = self.targets[loop][:, ::stride]
        b, t = y.shape
        test = np.repeat(self.test_members, t)
        return f.reshape(b * t, 3), y.reshape(b * t), test

    def split_indices(
        self, loop: str, stride: int, val_ratio: float, seed: int
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``X, Y`` and (train, val, test) indices: a seeded random train/val split of the
        training members' samples, the held-out members' samples as the test set."""
        x, y, test = self.arrays(loop, stride)
        pool = np.flatnonzero(~test)
        rng = np.random.default_rng(seed)
        perm = rng.permutation(pool)
        n_val = int(round(val_ratio * pool.size))
        val = np.sort(perm[:n_val])
        tr = np.sort(perm[n_val:])
        return x, y, (tr, val, np.flatnonzero(test))


def record_teacher(
    teacher: TwoLoopController,
    vehicle: Vehicle,
    *,
    features: str = "fopid",
    feature_options: dict[str, dict[str, Any]] | None = None,
    duration: float = 40.0,
    members_per_reference: int = 5,
    test_per_reference: int = 1,
    offset_scale: Sequence[float] = (0.1, 0.1, 0.3),
    measurement_noise: Sequence[float] | None = SENSOR_NOISE,
    voltage_limit: float | None = None,
    references: list[Reference] | None = None,
    seed: int = 0,
    dt: float = 0.01,
    progress: bool = False,
) -> TeacherData:
    """Run the teacher on all references and offsets in one batched simulation.

    Parameters
    ----------
    teacher : TwoLoopController
        The FOPID (its own ``voltage_limit`` is what its anti-windup knows about).
    vehicle : Vehicle
    features : {"fopid", "delays"}
    feature_options : dict, optional
        Per loop ``lam, mu, derivative_filter, realization`` of the ``"fopid"`` features
        (default: the teacher's own).
    duration : float
        Simulated time of every member [s].
    members_per_reference : int
        Training members per reference (the first starts exactly on the reference).
    test_per_reference : int
        Held-out members per reference (random offsets, own noise).
    offset_scale : (dx, dy, dθ)
        Offsets are uniform in ``±offset_scale`` [m, m, rad].
    measurement_noise : sequence of float, optional
        Noise standard deviations of the measured state.
    voltage_limit : float, optional
        Actuator limit of the simulation [V]; when it clips, the teacher's anti-windup is told
        (through :meth:`~agvtrack.control.base.Controller.applied`), as in any other run.
    references : list of Reference, optional
        Default :func:`training_references`.
    seed : int
        Seeds offsets and noise.
    dt : float
        Simulation step [s].
    progress : bool
        Show the simulation's progress bar.
    """
    refs = training_references(duration) if references is None else references
    per = members_per_reference + test_per_reference
    n_ref = len(refs)
    member_reference = np.repeat(np.arange(n_ref), per)
    test = np.tile(np.r_[np.zeros(members_per_reference), np.ones(test_per_reference)], n_ref)
    test = test.astype(bool)
    rng = np.random.default_rng(seed)
    b = n_ref * per
    offsets = rng.uniform(-1.0, 1.0, (b, 3)) * np.asarray(offset_scale, dtype=float)
    offsets[::per] = 0.0  # the first member of each reference starts on it
    n = vehicle.n_states
    state0 = np.zeros((b, n))
    for i, r in enumerate(refs):
        state0[member_reference == i, :3] = r.initial_pose
    state0[:, :3] += offsets

    ts = teacher.sample_time
    n_samples = int(round(duration / ts))
    grid = np.arange(n_samples + 1) * ts
    if feature_options is None:
        feature_options = {
            loop: {
                "lam": float(getattr(teacher, loop).lam),
                "mu": float(getattr(teacher, loop).mu),
                "derivative_filter": float(getattr(teacher, loop).derivative_filter),
                "realization": getattr(teacher, loop).realization,
            }
            for loop in LOOPS
        }
    extractors = {
        loop: FeatureExtractor(
            features,  # type: ignore[arg-type]
            sample_time=ts,
            **(feature_options.get(loop, {}) if features == "fopid" else {}),
        )
        for loop in LOOPS
    }
    recorder = TeacherRecorder(teacher, extractors)
    noise = None if measurement_noise is None else np.zeros(n)
    if measurement_noise is not None:
        noise[: len(measurement_noise)] = measurement_noise
    simulate(
        vehicle,
        recorder,
        [_Held(refs[i], duration) for i in member_reference],
        duration=n_samples * ts,
        dt=dt,
        initial_state=state0,
        voltage_limit=voltage_limit,
        measurement_noise=noise,
        seed=seed,
        progress=progress,
    )
    recorded = recorder.features[:, :n_samples]
    outputs = recorder.targets[:, :n_samples]
    return TeacherData(
        features={loop: recorded[:, :, 3 * i : 3 * i + 3] for i, loop in enumerate(LOOPS)},
        targets={loop: outputs[:, :, i] for i, loop in enumerate(LOOPS)},
        errors={loop: recorded[:, :, 6 + i] for i, loop in enumerate(LOOPS)},
        t=grid[:n_samples],
        test_members=test,
        member_reference=member_reference,
        offsets=offsets,
        references=[f"{r.name} {r.to_dict()}" for r in refs],
        info={
            "features": features,
            "feature_options": feature_options,
            "duration": duration,
            "members": b,
            "members_per_reference": members_per_reference,
            "test_per_reference": test_per_reference,
            "offset_scale": list(offset_scale),
            "measurement_noise": None if measurement_noise is None else list(measurement_noise),
            "voltage_limit": voltage_limit,
            "seed": seed,
        },
    )
