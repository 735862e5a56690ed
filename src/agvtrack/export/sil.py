"""Software in the loop: exported artefacts back as :class:`~agvtrack.control.base.Controller`\\ s.

:func:`load_c` builds the C files :func:`~agvtrack.export.to_c` wrote with the system C compiler
and runs them through :mod:`ctypes`; :func:`load_onnx` runs a graph of
:func:`~agvtrack.export.to_onnx` with ``onnxruntime``. Both return controllers that
:func:`agvtrack.sim.simulate` drives like any other (batch-first, one state per member), so the
deployed artefact is what a closed-loop test exercises.

Both feed the artefact the same two arrays every sample: the measurement ``[x, y, θ, v, ω]``
[m, m, rad, m/s, rad/s] and the reference sample ``[x_r, y_r, θ_r, v_r, ω_r, v̇_r, ω̇_r]``, in
the artefact's precision (float64 or float32); the voltages come back as float64. A law that
sees the reference ahead (the preview tracker) is also fed its ``preview``: the ``x, y, v, ω``
of the ``reference`` given to the loader at each of the artefact's preview times after the
sample, as the Python controller samples its own reference.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack.control.base import Controller, Observation
from agvtrack.errors import ConfigError

__all__ = ["CFLAGS", "CompiledController", "OnnxController", "load_c", "load_onnx"]

#: Flags :func:`load_c` compiles with (the strict set the exports are written for).
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", "-fPIC", "-shared")

_REFERENCE_FIELDS = ("x", "y", "theta", "v", "omega", "dv", "domega")
_DTYPES = {"float64": np.float64, "float32": np.float32}


def _observation_arrays(obs: Observation, dtype: type) -> tuple[np.ndarray, np.ndarray]:
    """Measurement ``(B, 5)`` and reference sample ``(B, 7)`` of an observation, contiguous."""
    state = np.asarray(obs.state, dtype=float)
    batch = state.shape[0]
    reference = np.stack(
        [
            np.broadcast_to(np.asarray(getattr(obs.reference, f), float), (batch,))
            for f in _REFERENCE_FIELDS
        ],
        axis=-1,
    )
    return (
        np.ascontiguousarray(state[:, :5], dtype=dtype),
        np.ascontiguousarray(reference, dtype=dtype),
    )


def _as_reference(reference: Any) -> Any:
    """A :class:`~agvtrack.trajectory.Reference` (or its dict) or ``None``, validated."""
    from agvtrack.control.pure_pursuit import as_reference

    return as_reference(reference)


def _compiler() -> str:
    for candidate in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if candidate and shutil.which(candidate):
            return str(shutil.which(candidate))
    raise ConfigError("compiler", None, "a C compiler on PATH (cc, gcc or clang, or $CC)")


def _manifest(folder: Path, name: str | None) -> dict[str, Any]:
    from agvtrack.export.c import MANIFEST_KIND, MANIFEST_SUFFIX

    if not folder.is_dir():
        raise ConfigError("folder", str(folder), "a folder written by agvtrack.export.to_c")
    if name is None:
        found = sorted(folder.glob(f"*{MANIFEST_SUFFIX}"))
        if len(found) != 1:
            raise ConfigError(
                "name",
                None,
                f"the controller's name ({len(found)} controller exports in {folder})",
            )
        path = found[0]
    else:
        path = folder / f"{name}{MANIFEST_SUFFIX}"
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise ConfigError("name", name, f"a controller exported to {folder} by to_c") from None
    if not isinstance(document, dict) or document.get("kind") != MANIFEST_KIND:
        raise ConfigError("name", name, f"a controller exported to {folder} by to_c")
    if document.get("precision") not in _DTYPES:
        raise ConfigError("precision", document.get("precision"), list(_DTYPES))
    times = document.get("preview_times", [])
    if document.get("n_preview", 0) != len(times):
        raise ConfigError(
            "n_preview",
            document.get("n_preview"),
            f"the number of preview_times ({len(times)})",
        )
    return document


def _preview(obs: Observation, times: np.ndarray, reference: Any, dtype: type) -> np.ndarray:
    """The reference ahead ``(B, P, 4)`` (``x, y, v, ω`` at ``obs.t + times``) as the preview
    tracker sees it: from ``reference``, or the arc the observed sample extrapolates."""
    from agvtrack.control.preview_tracker import preview_window

    batch = np.asarray(obs.state).shape[0]
    window = preview_window(reference, obs.t, obs.reference, batch, times)
    return np.ascontiguousarray(np.stack(window, axis=-1), dtype=dtype)


class CompiledController(Controller):
    """A controller exported to C, compiled and called through :mod:`ctypes`.

    Built by :func:`load_c`. Each batch member has its own ``NAME_state`` (raw memory of
    ``NAME_state_size()`` bytes); :meth:`step` calls ``NAME_update`` once per member and
    :meth:`applied` ``NAME_applied``.
    """

    def __init__(
        self, library: ctypes.CDLL, manifest: dict[str, Any], reference: Any = None
    ) -> None:
        self.manifest = manifest
        self.reference = reference
        #: ``"twist"`` for a twist law (its step returns ``[v, ω]``: wrap it in a TwistDrive)
        self.output = str(manifest.get("output", "voltage"))
        self._preview_times = np.asarray(manifest.get("preview_times", []), dtype=float)
        self.name = str(manifest["name"])
        self.sample_time = float(manifest["sample_time"])
        self.precision = str(manifest["precision"])
        self._dtype = _DTYPES[self.precision]
        self._library = library
        prefix = self.name
        self._update = getattr(library, f"{prefix}_update")
        self._update.restype = ctypes.c_int
        self._update.argtypes = [ctypes.c_void_p] * (6 if self._preview_times.size else 5)
        self._reset = getattr(library, f"{prefix}_reset")
        self._reset.restype = None
        self._reset.argtypes = [ctypes.c_void_p]
        self._applied = getattr(library, f"{prefix}_applied")
        self._applied.restype = None
        self._applied.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        size = getattr(library, f"{prefix}_state_size")
        size.restype = ctypes.c_ulong
        self._state_bytes = int(size())
        self._states: list[ctypes.Array] | None = None

    def reset(self, batch_size: int) -> None:
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
            raise ConfigError("batch_size", batch_size, "an integer >= 1")
        self._states = [
            ctypes.create_string_buffer(self._state_bytes) for _ in range(int(batch_size))
        ]
        for state in self._states:
            self._reset(ctypes.addressof(state))

    def step(self, obs: Observation) -> np.ndarray:
        if self._states is None:
            raise RuntimeError(f"{self.name}.step called before reset(batch_size)")
        measurement, reference = _observation_arrays(obs, self._dtype)
        if measurement.shape[0] != len(self._states):
            raise ValueError(
                f"obs.state: expected {len(self._states)} batch members, "
                f"got shape {obs.state.shape}"
            )
        voltages = np.empty((measurement.shape[0], 2), dtype=self._dtype)
        row = self._dtype(0).nbytes
        ahead: tuple = ()
        if self._preview_times.size:
            # without a reference the C law extrapolates the sample's arc itself (NULL)
            preview = None
            if self.reference is not None:
                preview = _preview(obs, self._preview_times, self.reference, self._dtype)
            width = 4 * self._preview_times.size * row
        for b, state in enumerate(self._states):
            address = ctypes.addressof(state)
            if self._preview_times.size:
                ahead = (None if preview is None else preview.ctypes.data + b * width,)
            status = self._update(
                measurement.ctypes.data + b * 5 * row,
                reference.ctypes.data + b * 7 * row,
                *ahead,
                address,
                voltages.ctypes.data + b * 2 * row,
                address,
            )
            if status != 0:
                raise RuntimeError(
                    f"{self.name}_update returned {status} at t = {obs.t} s (a full-memory "
                    "Grünwald–Letnikov history is exhausted: export with a larger gl_samples)"
                )
        return voltages.astype(np.float64)

    def applied(self, voltages: np.ndarray) -> None:
        if self._states is None:
            return
        applied = np.ascontiguousarray(voltages, dtype=self._dtype)
        row = self._dtype(0).nbytes
        for b, state in enumerate(self._states):
            self._applied(ctypes.addressof(state), applied.ctypes.data + b * 2 * row)

    def config(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": type(self).__name__,
            "law": self.manifest.get("law"),
            "precision": self.precision,
            "sample_time": self.sample_time,
        }


def load_c(
    folder: str | os.PathLike[str],
    name: str | None = None,
    *,
    build_folder: str | os.PathLike[str] | None = None,
    reference: Any = None,
) -> CompiledController:
    """Compile a controller exported by :func:`~agvtrack.export.to_c` and load it.

    Parameters
    ----------
    folder : path-like
        The folder ``to_c`` wrote ``NAME.c``, ``NAME.h`` and ``NAME.agvtrack-c.json`` to.
    name : str, optional
        The controller's C name; needed only when the folder holds several.
    build_folder : path-like, optional
        Where the shared library goes and stays (default: a private temporary folder, removed
        once the library is loaded).
    reference : Reference, optional
        For a law that sees the reference ahead (the preview tracker): the reference its
        ``preview`` input is sampled from, as the Python controller's own ``reference``;
        without one the C code extrapolates the arc of the reference sample (``NULL``).

    Returns
    -------
    CompiledController
        A batch-first :class:`~agvtrack.control.base.Controller`.

    Raises
    ------
    ConfigError
        Without a C compiler, for a folder without a controller export, or when the code does
        not compile under :data:`CFLAGS` (the compiler's message in the error).
    """
    folder = Path(folder)
    manifest = _manifest(folder, name)
    source = folder / str(manifest["source"])
    code = source.read_bytes()
    digest = hashlib.sha256(code).hexdigest()[:16]
    private = build_folder is None
    out_folder = Path(tempfile.mkdtemp(prefix="agvtrack-c-")) if private else Path(build_folder)
    try:
        out_folder.mkdir(parents=True, exist_ok=True)
        library = out_folder / f"lib{manifest['name']}_{digest}.so"
        command = [_compiler(), *CFLAGS, f"-I{folder}", str(source), "-o", str(library), "-lm"]
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise ConfigError("folder", str(folder), f"C that compiles ({done.stderr.strip()})")
        handle = ctypes.CDLL(str(library))
    finally:
        if private:  # the loaded library stays mapped once its file is gone
            shutil.rmtree(out_folder, ignore_errors=True)
    return CompiledController(handle, manifest, _as_reference(reference))


class OnnxController(Controller):
    """A controller exported to ONNX, run with ``onnxruntime``. Built by :func:`load_onnx`.

    The graph takes ``measurement (B, 5)`` and ``reference (B, 7)`` and returns ``voltages
    (B, 2)``; a stateful law also takes ``state (B, n)`` and ``applied (B, 2)`` (the voltages
    applied after the previous sample: the graph's own, or what :meth:`applied` reported) and
    returns ``state_out``. The whole batch runs in one call per sample.
    """

    def __init__(self, session: Any, metadata: dict[str, str], reference: Any = None) -> None:
        self._session = session
        self.reference = reference
        #: ``"twist"`` for a twist law (its step returns ``[v, ω]``: wrap it in a TwistDrive)
        self.output = metadata.get("output", "voltage")
        self._preview_times = np.asarray(json.loads(metadata.get("preview_times", "[]")), float)
        self.name = metadata.get("name", "onnx_controller")
        self.sample_time = float(metadata["sample_time"])
        self.precision = metadata.get("precision", "float64")
        if self.precision not in _DTYPES:
            raise ConfigError("precision", self.precision, list(_DTYPES))
        self.metadata = metadata
        self._dtype = _DTYPES[self.precision]
        self._inputs = {i.name for i in session.get_inputs()}
        self._initial = np.asarray(json.loads(metadata.get("initial_state", "[]")), float)
        self._state: np.ndarray | None = None
        self._applied: np.ndarray | None = None
        self._batch: int | None = None

    def reset(self, batch_size: int) -> None:
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
            raise ConfigError("batch_size", batch_size, "an integer >= 1")
        self._batch = int(batch_size)
        self._state = np.ascontiguousarray(
            np.broadcast_to(self._initial, (self._batch, self._initial.size)), dtype=self._dtype
        )
        self._applied = np.zeros((self._batch, 2), dtype=self._dtype)

    def step(self, obs: Observation) -> np.ndarray:
        if self._batch is None:
            raise RuntimeError(f"{self.name}.step called before reset(batch_size)")
        measurement, reference = _observation_arrays(obs, self._dtype)
        feeds = {"measurement": measurement, "reference": reference}
        if "preview" in self._inputs:
            feeds["preview"] = _preview(obs, self._preview_times, self.reference, self._dtype)
        if "state" in self._inputs:
            feeds["state"] = self._state
        if "applied" in self._inputs:
            feeds["applied"] = self._applied
        outputs = self._session.run(None, feeds)
        voltages = outputs[0]
        if len(outputs) > 1:
            self._state = outputs[1]
            self._applied = np.array(voltages, dtype=self._dtype)
        return np.asarray(voltages, dtype=np.float64)

    def applied(self, voltages: np.ndarray) -> None:
        if self._applied is not None:
            self._applied = np.ascontiguousarray(voltages, dtype=self._dtype)

    def config(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": type(self).__name__,
            "law": self.metadata.get("law"),
            "precision": self.precision,
            "sample_time": self.sample_time,
        }


def load_onnx(path: str | os.PathLike[str], reference: Any = None) -> OnnxController:
    """Load a controller graph written by :func:`~agvtrack.export.to_onnx` (``onnxruntime``).

    ``reference``: for the preview tracker's graph, the reference its ``preview`` input is
    sampled from (as the Python controller's own); without one it is fed the arc the
    reference sample extrapolates, computed as the Python law does.

    Raises
    ------
    ConfigError
        Without ``onnxruntime``, or for a file that is not a controller graph of agvtrack.
    """
    try:
        import onnxruntime
    except ImportError:
        raise ConfigError(
            "export.format", "onnx", "the onnxruntime package installed (pip install onnxruntime)"
        ) from None
    path = Path(path)
    if not path.is_file():
        raise ConfigError("path", str(path), "an existing ONNX file")
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    try:
        session = onnxruntime.InferenceSession(
            str(path), options, providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # onnxruntime raises its own exception types
        raise ConfigError("path", str(path), f"an ONNX model onnxruntime loads ({exc})") from None
    metadata = dict(session.get_modelmeta().custom_metadata_map)
    if "sample_time" not in metadata or metadata.get("kind") != "agvtrack_controller":
        raise ConfigError("path", str(path), "a controller graph written by to_onnx")
    return OnnxController(session, metadata, _as_reference(reference))
