"""Saving and loading: atomic writes, versioned JSON and NPZ (never pickle)."""

from __future__ import annotations

import io as _io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack.errors import ModelFileError

SCHEMA_VERSION = 1


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    A reader never sees a half-written file: either the old content or the new one.

    Parameters
    ----------
    path : path-like
        Destination file; parent folders are created.
    data : bytes
        Content to write.

    Returns
    -------
    Path
        The destination path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp creates the file owner-only (0600); give it the mode a plain open() would.
        os.chmod(tmp, 0o666 & ~_current_umask())
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _to_jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def write_json(path: str | os.PathLike[str], payload: dict[str, Any], *, kind: str) -> Path:
    """Write ``payload`` as versioned JSON: ``{"schema_version", "kind", ...payload}``.

    NumPy arrays and scalars are converted to lists and numbers; non-finite floats to
    ``null``/``"inf"``/``"-inf"`` so the file stays strict JSON.
    """
    document = {"schema_version": SCHEMA_VERSION, "kind": kind, **payload}
    text = json.dumps(_to_jsonable(document), indent=2, allow_nan=False)
    return atomic_write_text(path, text + "\n")


def read_json(path: str | os.PathLike[str], *, kind: str) -> dict[str, Any]:
    """Read a file written by :func:`write_json` and check its kind and schema version.

    Raises
    ------
    ModelFileError
        If the file is missing, is not JSON, or has another kind or schema version.
    """
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: not a valid JSON file ({exc})") from None
    if not isinstance(document, dict):
        raise ModelFileError(f"{path}: expected a JSON object at the top level")
    if document.get("kind") != kind:
        raise ModelFileError(f"{path}: kind is {document.get('kind')!r}; expected {kind!r}")
    version = document.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ModelFileError(
            f"{path}: schema_version is {version!r}; this agvtrack reads {SCHEMA_VERSION}"
        )
    return document


def write_npz(path: str | os.PathLike[str], arrays: dict[str, np.ndarray], *, kind: str) -> Path:
    """Write arrays to a compressed NPZ file atomically, tagged with kind and schema version."""
    buffer = _io.BytesIO()
    np.savez_compressed(
        buffer,
        schema_version=np.array(SCHEMA_VERSION),
        kind=np.array(kind),
        **{k: np.asarray(v) for k, v in arrays.items()},
    )
    return atomic_write_bytes(path, buffer.getvalue())


def read_npz(path: str | os.PathLike[str], *, kind: str) -> dict[str, np.ndarray]:
    """Read an NPZ file written by :func:`write_npz` (object arrays refused: no pickle)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file") from None
    except (ValueError, OSError) as exc:
        raise ModelFileError(f"{path}: not a valid NPZ file ({exc})") from None
    if str(arrays.pop("kind", "")) != kind:
        raise ModelFileError(f"{path}: not an agvtrack {kind!r} file")
    version = int(arrays.pop("schema_version", -1))
    if version != SCHEMA_VERSION:
        raise ModelFileError(
            f"{path}: schema_version is {version}; this agvtrack reads {SCHEMA_VERSION}"
        )
    return arrays


class RunFolder:
    """A run's output folder that is either complete or clearly marked failed.

    Files are written into a hidden sibling folder ``.NAME.partial``; on success it replaces
    ``NAME`` in one rename (an older ``NAME`` is removed first); on an exception it is renamed
    ``NAME.failed`` with ``FAILED.txt`` holding the error, and the exception propagates.

    Examples
    --------
    >>> with RunFolder("runs/demo") as folder:  # doctest: +SKIP
    ...     write_json(folder / "metrics.json", {...}, kind="metrics")
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.partial = self.path.parent / f".{self.path.name}.partial"
        self.failed = self.path.parent / f"{self.path.name}.failed"

    def __enter__(self) -> Path:
        import shutil

        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() and not self.path.is_dir():
            from agvtrack.errors import ConfigError

            raise ConfigError("--out", str(self.path), "a folder path (a file is in the way)")
        shutil.rmtree(self.partial, ignore_errors=True)
        self.partial.mkdir()
        return self.partial

    def __exit__(self, exc_type, exc, tb) -> None:  # noqa: ANN001
        import shutil

        if exc_type is None:
            shutil.rmtree(self.failed, ignore_errors=True)
            if self.path.exists():
                shutil.rmtree(self.path)
            os.replace(self.partial, self.path)
            return
        shutil.rmtree(self.failed, ignore_errors=True)
        (self.partial / "FAILED.txt").write_text(f"{exc_type.__name__}: {exc}\n", encoding="utf-8")
        os.replace(self.partial, self.failed)
