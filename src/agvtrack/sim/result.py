"""Results of closed-loop runs: :class:`SimResult` and its typed :class:`Metrics`."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from agvtrack import metrics as _metrics
from agvtrack.errors import ConfigError
from agvtrack.io import atomic_write_text, read_npz, write_npz
from agvtrack.metrics import Metrics
from agvtrack.trajectory import ReferenceSample

__all__ = ["STATE_LABELS", "Metrics", "SimResult"]

STATE_LABELS = ("x", "y", "theta", "v", "omega", "i_R", "i_L")


@dataclass
class SimResult:
    """Time series of one batched closed-loop run.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Time grid [s].
    state : ndarray, shape (B, T, n)
        True plant state ``[x, y, θ, v, ω(, i_R, i_L)]``.
    reference : ReferenceSample
        Reference on the time grid: fields of shape ``(T,)`` for one reference shared by the
        batch, ``(B, T)`` when every member tracked its own reference.
    voltages : ndarray, shape (B, T, 2)
        Applied motor voltages ``[E_R, E_L]`` [V] (after saturation); the value at sample k is
        the one held over ``[t_k, t_{k+1})``; the last sample repeats the previous one.
    currents : ndarray, shape (B, T, 2)
        Armature currents [A].
    diverged : ndarray of bool, shape (B,)
        Members whose simulation diverged (only with ``on_divergence="flag"``; their state is
        frozen from the first bad step on).
    info : dict
        Settings and wall time of the run: ``kernel`` (``"compiled"`` or ``"numpy"``),
        ``wall_time`` of the loop [s] and ``compiled_time``, the part of it spent in compiled
        code [s] (``None`` on the NumPy loop), among others.
    """

    t: np.ndarray
    state: np.ndarray
    reference: ReferenceSample
    voltages: np.ndarray
    currents: np.ndarray
    diverged: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def batch_size(self) -> int:
        """Number of batch members B."""
        return self.state.shape[0]

    @property
    def heading_error(self) -> np.ndarray:
        """Wrapped heading error ``θ_d − θ`` [rad], shape (B, T)."""
        return _metrics.heading_error(self.reference.theta, self.state[..., 2])

    @property
    def speed_error(self) -> np.ndarray:
        """Speed error ``v_d − v`` [m/s], shape (B, T)."""
        return _metrics.speed_error(self.reference.v, self.state[..., 3])

    @property
    def position_error(self) -> np.ndarray:
        """Distance from the reference point at the same time [m], shape (B, T)."""
        ref = self.reference
        return _metrics.position_error(ref.x, ref.y, self.state[..., 0], self.state[..., 1])

    def robot_frame_errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Along-track, cross-track [m] and heading [rad] errors in the robot frame, each (B, T)."""
        ref = self.reference
        s = self.state
        return _metrics.robot_frame_errors(ref.x, ref.y, ref.theta, s[..., 0], s[..., 1], s[..., 2])

    @property
    def along_track(self) -> np.ndarray:
        """Along-track error [m], shape (B, T)."""
        return self.robot_frame_errors()[0]

    @property
    def cross_track(self) -> np.ndarray:
        """Cross-track error [m], shape (B, T)."""
        return self.robot_frame_errors()[1]

    def metrics(self) -> dict[str, np.ndarray]:
        """Tracking metrics of every batch member (see :func:`agvtrack.metrics.tracking_summary`).

        Returns
        -------
        dict of str to ndarray of shape (B,)
        """
        return _metrics.tracking_summary(
            self.t,
            self.heading_error,
            self.speed_error,
            self.position_error,
            self.cross_track,
            self.voltages,
            self.currents,
        )

    def tracking_metrics(self) -> Metrics:
        """The same summary as :meth:`metrics`, typed: a frozen :class:`Metrics` of (B,) arrays."""
        return Metrics.from_summary(self.metrics())

    def member_reference(self, member: int) -> ReferenceSample:
        """The reference batch member ``member`` tracked (fields of shape ``(T,)``)."""
        if not 0 <= member < self.batch_size:
            raise ConfigError("member", member, f"an index in [0, {self.batch_size})")
        ref = self.reference
        if np.ndim(ref.x) == 1:
            return ref
        return ReferenceSample(**{f.name: getattr(ref, f.name)[member] for f in fields(ref)})

    def to_csv(self, path: str | Path, member: int = 0) -> Path:
        """Write one batch member's time series as CSV (one row per sample), atomically."""
        ref = self.member_reference(member)
        n = self.state.shape[-1]
        columns = {"t": self.t}
        columns |= {STATE_LABELS[i]: self.state[member, :, i] for i in range(n)}
        columns |= {f"{name}_ref": getattr(ref, name) for name in ("x", "y", "theta", "v", "omega")}
        columns |= {
            "E_R": self.voltages[member, :, 0],
            "E_L": self.voltages[member, :, 1],
            "i_R": self.currents[member, :, 0],
            "i_L": self.currents[member, :, 1],
            "heading_error": self.heading_error[member],
            "speed_error": self.speed_error[member],
            "position_error": self.position_error[member],
            "cross_track": self.cross_track[member],
        }
        table = np.column_stack(list(columns.values()))
        lines = [",".join(columns)]
        row_format = ",".join(["%.10g"] * table.shape[1])  # one format per row, not per value
        lines += [row_format % tuple(row) for row in table.tolist()]
        return atomic_write_text(path, "\n".join(lines) + "\n")

    def save(self, path: str | Path) -> Path:
        """Save the whole result as a versioned NPZ file (no pickle)."""
        arrays = {
            "t": self.t,
            "state": self.state,
            "voltages": self.voltages,
            "currents": self.currents,
            "diverged": self.diverged,
        }
        arrays |= {
            f"reference_{f.name}": getattr(self.reference, f.name) for f in fields(ReferenceSample)
        }
        return write_npz(path, arrays, kind="sim_result")

    @classmethod
    def load(cls, path: str | Path) -> SimResult:
        """Load a result written by :meth:`save`."""
        arrays = read_npz(path, kind="sim_result")
        reference = ReferenceSample(
            **{f.name: arrays[f"reference_{f.name}"] for f in fields(ReferenceSample)}
        )
        return cls(
            t=arrays["t"],
            state=arrays["state"],
            reference=reference,
            voltages=arrays["voltages"],
            currents=arrays["currents"],
            diverged=arrays["diverged"],
        )
