"""Saving and loading: atomic writes, versioned JSON and NPZ (never pickle)."""

from __future__ import annotations

import fcntl
import io as _io
import json
import math
import os
import re
import secrets
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO, NoReturn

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


def read_json(path: str | os.PathLike[str], *, kind: str, field: str = "file") -> dict[str, Any]:
    """Read a file written by :func:`write_json` and check its kind and schema version.

    Parameters
    ----------
    path : path-like
        The file.
    kind : str
        The kind it must hold.
    field : str
        Named (with the path) by the error if parsing the file would not fit in memory.

    Raises
    ------
    ModelFileError
        If the file is missing, is not JSON, or has another kind or schema version.
    ConfigError
        If parsing it would take more than :func:`agvtrack._validate.memory_limit` (checked
        before it is read, see :func:`plan_text_memory`).
    """
    path = Path(path)

    def refuse(reason: str) -> ModelFileError:
        if reason == "an existing file":
            return ModelFileError(f"{path}: no such file")
        return ModelFileError(f"{path}: expected {reason}")

    planned = plan_text_memory(field, str(path), "json")
    data = read_limited(path, MAX_FILE_BYTES["json"], refuse, planned=planned)
    try:
        document = json.loads(data.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: not a valid JSON file ({exc})") from None
    except RecursionError:
        document = None  # nested deeper than Python's stack: refused just below
    if document is None or nesting_depth(document) > MAX_NESTING:
        raise ModelFileError(f"{path}: expected JSON nested at most {MAX_NESTING} levels deep")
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


def read_npz(
    path: str | os.PathLike[str], *, kind: str, field: str = "file"
) -> dict[str, np.ndarray]:
    """Read an NPZ file written by :func:`write_npz` (object arrays refused: no pickle).

    Parameters
    ----------
    path : path-like
        The file.
    kind : str
        The kind it must hold.
    field : str
        Named (with the path) by the error if its arrays would not fit in memory.

    Raises
    ------
    ModelFileError
        If the file is missing, not a regular file, larger than ``MAX_FILE_BYTES["npz"]``, not
        a valid NPZ file, or has another kind or schema version.
    ConfigError
        If its arrays would take more than :func:`agvtrack._validate.memory_limit` once loaded
        (:func:`check_npz_memory`, before any is decompressed).
    """
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file") from None
    except OSError as exc:
        raise ModelFileError(f"{path}: expected a readable file ({exc.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        raise ModelFileError(f"{path}: expected a regular NPZ file")
    if info.st_size > MAX_FILE_BYTES["npz"]:
        raise ModelFileError(
            f"{path}: expected an NPZ file of at most {format_size(MAX_FILE_BYTES['npz'])}"
        )
    check_npz_memory(field, path)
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


#: Longest path agvtrack writes or reads [bytes] (Linux's PATH_MAX, less room for the
#: temporary names written beside a file).
MAX_PATH_BYTES = 4000
#: Longest name of one path component [bytes] (NAME_MAX of common file systems, less the
#: longest prefix and suffix agvtrack adds to a name: ``.NAME.<pid>-<random>.partial``).
MAX_NAME_BYTES = 200


def check_path_length(field: str, path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path if it and each of its names are short enough for any file system.

    Raises
    ------
    ConfigError
        Naming ``field`` if the path is longer than :data:`MAX_PATH_BYTES` bytes or one of its
        names longer than :data:`MAX_NAME_BYTES` bytes (both as UTF-8), or holds a NUL.
    """
    from agvtrack.errors import ConfigError

    text = os.fspath(path)
    shown = text if len(text) <= 80 else f"{text[:60]}...({len(text)} characters)"
    allowed = (
        f"a path of at most {MAX_PATH_BYTES} bytes whose names are at most "
        f"{MAX_NAME_BYTES} bytes each"
    )
    if "\0" in text:
        raise ConfigError(field, shown.replace("\0", "\\0"), f"{allowed}, without NUL")
    encoded = os.fsencode(text)
    if len(encoded) > MAX_PATH_BYTES or any(
        len(part) > MAX_NAME_BYTES for part in encoded.split(b"/")
    ):
        raise ConfigError(field, shown, allowed)
    return Path(path)


#: Largest file of each kind agvtrack reads whole [bytes]; a larger one is refused before it is
#: read. ``json`` covers networks and tracker weights, ``csv`` training data and a run
#: folder's ``timeseries.csv`` (about 850,000 rows, 2.4 h at 100 Hz; parsing text takes several
#: times its size in memory), ``npz`` a saved simulation result.
MAX_FILE_BYTES: dict[str, int] = {
    "toml": 1 << 20,
    "json": 64 << 20,
    "waypoints": 16 << 20,
    "csv": 128 << 20,
    "npz": 4 << 30,
}
#: Deepest nesting of tables and arrays in a TOML or JSON file agvtrack reads.
MAX_NESTING = 32


def read_limited(
    path: str | os.PathLike[str],
    limit: int,
    error: Callable[[str], Exception],
    *,
    planned: Callable[[int, BinaryIO], None] | None = None,
) -> bytes:
    """The content of the regular file ``path``, refused if it holds more than ``limit`` bytes.

    At most ``limit + 1`` bytes are read, so a device (``/dev/zero``), a pipe or a huge file
    costs no time nor memory: anything but a regular file is refused before reading.

    Parameters
    ----------
    path : path-like
        The file.
    limit : int
        Largest size accepted [bytes].
    error : callable
        ``error(reason)`` builds the exception raised (the caller names its field); reasons
        are ``"an existing file"``, ``"a file (this is a folder)"``, ``"a regular file ..."``,
        ``"a file of at most N ..."`` and ``"a readable file (...)"``.
    planned : callable, optional
        ``planned(size, handle)`` checks the memory that reading and parsing the file would take
        before it is read whole (and raises if it is too much): :func:`plan_text_memory`,
        :func:`plan_table_memory`. ``handle`` is the open file at its start; it may read it
        in blocks (it is put back at the start after).

    Raises
    ------
    Exception
        What ``error`` returns, for a missing, special, unreadable or too large file, and
        what ``planned`` raises.
    """
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO with no writer would otherwise wait for one
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise error("an existing file") from None
    except IsADirectoryError:
        raise error("a file (this is a folder)") from None
    except OSError as exc:
        raise error(f"a readable file ({exc.strerror or exc})") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        if stat.S_ISDIR(info.st_mode):
            raise error("a file (this is a folder)")
        raise error("a regular file (not a device, pipe or socket)")
    with os.fdopen(fd, "rb") as handle:
        if info.st_size > limit:
            size = format_size(info.st_size)
            raise error(f"a file of at most {format_size(limit)} (this one holds {size})")
        try:
            if planned is not None:
                planned(info.st_size, handle)
                handle.seek(0)
            data = handle.read(limit + 1)
        except OSError as exc:
            raise error(f"a readable file ({exc.strerror or exc})") from None
    if len(data) > limit:  # it grew while we read it
        raise error(f"a file of at most {format_size(limit)}")
    return data


def count_csv_cells(handle: BinaryIO, block: int = 1 << 20) -> tuple[int, int]:
    """Lines and cells of a CSV file, counted in blocks of ``block`` bytes from where ``handle``
    stands, without holding the file.

    Both are bounds of what a CSV reader makes of the file: a line ends at ``\\n`` or ``\\r``
    (so a ``\\r\\n`` ending counts twice), and every comma separates cells (quoted ones too).

    Returns
    -------
    rows, cells : int
        Lines (a last one without an ending included) and cells (commas plus lines).
    """
    rows = separators = 0
    last = b""
    while chunk := handle.read(block):
        rows += chunk.count(b"\n") + chunk.count(b"\r")
        separators += chunk.count(b",")
        last = chunk[-1:]
    if last not in (b"", b"\n", b"\r"):
        rows += 1
    return rows, separators + rows


def plan_text_memory(field: str, value: object, kind: str) -> Callable[[int, BinaryIO], None]:
    """A ``planned`` check for :func:`read_limited`: refuse a ``kind`` (``"json"``, ``"toml"``)
    file whose parsing would take more than :func:`agvtrack._validate.memory_limit`.

    The estimate is :func:`agvtrack._validate.parsed_text_bytes` of the file's size; the
    :class:`~agvtrack.errors.ConfigError` names ``field`` and ``value``.
    """
    from agvtrack._validate import check_memory, parsed_text_bytes

    def check(size: int, handle: BinaryIO) -> None:
        check_memory(
            field,
            value,
            parsed_text_bytes(size, kind),
            f"parsing its {format_size(size)} of {kind.upper()}",
            smaller="file",
        )

    return check


def plan_table_memory(field: str, value: object, kept: int = 0) -> Callable[[int, BinaryIO], None]:
    """A ``planned`` check for :func:`read_limited`: refuse a CSV file whose rows and cells
    would take more than :func:`agvtrack._validate.memory_limit` once read whole.

    The lines and cells are counted first (:func:`count_csv_cells`), then the estimate is
    :func:`agvtrack._validate.csv_table_bytes` (``kept`` numbers per row kept as floats).
    """
    from agvtrack._validate import check_memory, csv_table_bytes

    def check(size: int, handle: BinaryIO) -> None:
        rows, cells = count_csv_cells(handle)
        check_memory(
            field,
            value,
            csv_table_bytes(size, rows, cells, kept),
            f"reading its {rows} lines and {cells} cells ({format_size(size)})",
            smaller="file",
        )

    return check


def npz_array_bytes(path: str | os.PathLike[str]) -> int:
    """Memory the arrays of the NPZ file ``path`` take once loaded [bytes], read from its zip
    directory and each array's header without decompressing the data.

    Each member counts for the larger of its uncompressed size and what its ``.npy`` header
    declares (NumPy allocates the declared shape before reading). A file that is not a valid
    NPZ counts 0: :func:`numpy.load` then says what is wrong with it.
    """
    import zipfile

    total = 0
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                declared = 0
                if info.filename.endswith(".npy"):
                    with archive.open(info) as member:
                        version = np.lib.format.read_magic(member)
                        read_header = (
                            np.lib.format.read_array_header_1_0
                            if version == (1, 0)
                            else np.lib.format.read_array_header_2_0
                        )
                        shape, _, dtype = read_header(member)
                    declared = math.prod(shape) * dtype.itemsize
                total += max(info.file_size, declared)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, TypeError):
        return 0
    return total


def check_npz_memory(field: str, path: str | os.PathLike[str]) -> int:
    """Refuse the NPZ file ``path`` if its arrays would take more than
    :func:`agvtrack._validate.memory_limit` once loaded (:func:`npz_array_bytes`).

    Returns
    -------
    int
        The planned memory [bytes].

    Raises
    ------
    ConfigError
        Naming ``field`` and the path.
    """
    from agvtrack._validate import check_memory

    planned = npz_array_bytes(path)
    check_memory(field, os.fspath(path), planned, "loading its arrays", smaller="file")
    return planned


def format_size(size: int) -> str:
    """``size`` bytes as a short text (``"16 MiB"``)."""
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if size >= scale:
            return f"{size / scale:.3g} {unit}"
    return f"{size} bytes"


def nesting_depth(document: Any, limit: int = MAX_NESTING) -> int:
    """Depth of nested dicts and lists in ``document`` (a scalar is 0), counted up to
    ``limit + 1`` without recursion."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(document, 0)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            depth += 1
            deepest = max(deepest, depth)
            if depth > limit:
                return depth
            stack.extend(
                (child, depth) for child in (node.values() if isinstance(node, dict) else node)
            )
    return deepest


#: The middle of a run's staging folder name, ``.NAME.<pid>-<8 hex digits>.partial``.
_STAGING_MIDDLE = re.compile(r"[0-9]+-[0-9a-f]{8}")

RUN_MANIFEST = ".agvtrack-run.json"
"""File that marks a folder as written by agvtrack (the only folders ``--out`` may replace)."""


def is_run_folder(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is a folder holding agvtrack's run manifest (:data:`RUN_MANIFEST`)."""
    manifest = Path(path) / RUN_MANIFEST
    try:
        document = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(document, dict) and document.get("kind") == "run_folder"


def utc_timestamp() -> str:
    """The current time to the second in UTC, as weights and gains files record their date
    (``"2026-01-31T14:05:09Z"``)."""
    import datetime

    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def mark_run_folder(folder: str | os.PathLike[str], command: str) -> Path:
    """Write the manifest that marks ``folder`` as agvtrack's (schema version, command, date).

    Only folders so marked may later be replaced (:class:`RunFolder`) or deleted by agvtrack.
    """
    import datetime

    from agvtrack import __version__

    document = {
        "schema_version": SCHEMA_VERSION,
        "kind": "run_folder",
        "command": command,
        "agvtrack": __version__,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    return atomic_write_text(Path(folder) / RUN_MANIFEST, json.dumps(document, indent=2) + "\n")


def _is_empty_folder(path: Path) -> bool:
    try:
        return path.is_dir() and not any(path.iterdir())
    except OSError:
        return False


def _protected(path: Path) -> str | None:
    """Why ``path`` may never be an output folder (None if it may)."""
    resolved = path.resolve()
    cwd = Path.cwd().resolve()
    if resolved == Path(resolved.anchor):
        return "not the file-system root"
    if resolved == Path.home().resolve():
        return "not the home folder"
    if resolved == cwd:
        return "not the working folder itself"
    if resolved in cwd.parents:
        return "not a parent of the working folder"
    return None


def _remove_tree(path: Path) -> None:
    """Delete a folder agvtrack wrote (it holds the run manifest) or an empty one; anything
    else is left alone, whatever the caller checked before (files may appear meanwhile)."""
    import shutil

    if is_run_folder(path) or _is_empty_folder(path):
        shutil.rmtree(path, ignore_errors=True)


class RunFolder:
    """A run's output folder that is either complete or clearly marked failed.

    While a run writes, it holds an exclusive lock on ``.NAME.lock`` beside ``NAME`` (released by
    the kernel if the process dies), so a second run on the same folder is refused at once.
    Files are written into a hidden sibling folder ``.NAME.<pid>-<random>.partial``, unique to
    the run, that holds the manifest :data:`RUN_MANIFEST` (schema version, command, date). On
    success it becomes ``NAME``; on an exception (``KeyboardInterrupt`` included) it is renamed
    ``NAME.failed`` with ``FAILED.txt`` holding the error, and the exception propagates. A
    :class:`~agvtrack.errors.ConfigError` or :class:`~agvtrack.errors.ModelFileError` raised
    before anything was written in it (a bad option or input file a command checks only once
    it runs) leaves no folder at all.

    What may be replaced (checked by :meth:`check`, before any work):

    * ``NAME`` missing or an empty folder: always;
    * ``NAME`` written by agvtrack (it holds the manifest): only with ``force=True``;
    * anything else (a file, a folder with other files, ``.``, ``..``, ``/``, the home folder,
      a parent of the working folder): never;
    * a folder another run is writing (its lock is held): never, ``force=True`` included.

    A replacement is atomic: the old ``NAME`` is renamed ``.NAME.old``, the new folder renamed
    in, then the old one deleted; a ``.NAME.old`` left by a killed run is put back (or deleted
    once ``NAME`` is complete) on the next run, and so are the staging folders of killed runs
    (agvtrack's, and unlocked: no live run is writing them).

    Parameters
    ----------
    path : path-like
        The output folder ``NAME``.
    force : bool
        Replace an earlier agvtrack run folder at ``path``.
    command : str
        Recorded in the manifest (``"simulate"``).
    field : str
        Name of the option in error messages (``"--out"``).

    Examples
    --------
    >>> with RunFolder("runs/demo") as folder:  # doctest: +SKIP
    ...     write_json(folder / "metrics.json", {...}, kind="metrics")
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        force: bool = False,
        command: str = "run",
        field: str = "--out",
    ) -> None:
        self.path = Path(path)
        self.force = force
        self.command = command
        self.field = field
        run_id = f"{os.getpid()}-{secrets.token_hex(4)}"
        self.partial = self.path.parent / f".{self.path.name}.{run_id}.partial"
        self.failed = self.path.parent / f"{self.path.name}.failed"
        self.aside = self.path.parent / f".{self.path.name}.old"
        self.lock_path = self.path.parent / f".{self.path.name}.lock"
        self._lock_fd: int | None = None

    def _refuse(self, allowed: str) -> NoReturn:
        from agvtrack.errors import ConfigError

        raise ConfigError(self.field, str(self.path), allowed)

    def _acquire(self) -> None:
        """Take the folder's lock without waiting; refuse at once if another run holds it."""
        try:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as exc:
            self._refuse(f"a writable location ({exc.strerror or exc})")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            self._refuse_busy()
        self._lock_fd = fd
        # the run's pid, for a person who wonders who holds it (the lock is the kernel's)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())

    def _refuse_busy(self) -> NoReturn:
        self._refuse(
            f"a folder no other run is writing (another agvtrack run holds "
            f"{self.lock_path.name}: wait for it to end, or choose another folder)"
        )

    def _held_by_another(self) -> bool:
        """Whether another run holds the lock (probed without creating the lock file)."""
        try:
            fd = os.open(self.lock_path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return True
        finally:
            os.close(fd)  # closing releases the probe's shared lock
        return False

    def _release(self) -> None:
        # the lock file stays: deleting it would let two runs lock two different files
        if self._lock_fd is not None:
            fd, self._lock_fd = self._lock_fd, None
            os.close(fd)

    def _stale_staging(self) -> list[Path]:
        """Staging folders of earlier runs on ``NAME`` (dead ones, once the lock is ours)."""
        prefix = f".{self.path.name}."
        try:
            entries = list(self.path.parent.iterdir())
        except OSError:
            return []
        return [
            entry
            for entry in entries
            if entry.name.startswith(prefix)
            and entry.name.endswith(".partial")
            and entry != self.partial
            and (
                entry.name == f"{prefix}partial"  # the shared name of earlier versions
                or _STAGING_MIDDLE.fullmatch(entry.name[len(prefix) : -len(".partial")])
            )
        ]

    def _recover(self) -> None:
        """Finish or undo a swap a killed run left half done."""
        if not is_run_folder(self.aside):
            return
        if self.path.exists():
            _remove_tree(self.aside)  # the new NAME is complete: the old one was to go
        else:
            os.replace(self.aside, self.path)  # killed between the two renames: put it back

    def check(self) -> None:
        """Refuse an output path agvtrack may not write (see the class notes); no side effects
        other than recovering a leftover ``.NAME.old`` (only when no other run holds the
        folder's lock: call it inside the ``with`` block, or before it for an early answer).

        Raises
        ------
        ConfigError
            Naming the path and what is allowed.
        """
        if self.path.name in ("", ".", ".."):
            self._refuse("a folder name, not '.' or '..'")
        check_path_length(self.field, self.path)
        reason = _protected(self.path)
        if reason is not None:
            self._refuse(f"a folder for the run's files ({reason})")
        if self._lock_fd is not None:
            self._recover()
        elif self._held_by_another():
            self._refuse_busy()
        if self.path.exists() or self.path.is_symlink():
            if not self.path.is_dir() or self.path.is_symlink():
                self._refuse("a folder path (a file is in the way)")
            if is_run_folder(self.path):
                if not self.force:
                    self._refuse(
                        "a new folder; this is an earlier agvtrack run: pass --force to "
                        "replace it, or choose another folder"
                    )
            elif not _is_empty_folder(self.path):
                self._refuse(
                    "an empty or new folder, or an earlier agvtrack run folder: this one holds "
                    "files agvtrack did not write (nothing was deleted)"
                )
        if self.failed.exists() and not (
            is_run_folder(self.failed) or _is_empty_folder(self.failed)
        ):
            self._refuse(f"a folder whose {self.failed.name} is agvtrack's or absent")

    def __enter__(self) -> Path:
        self.check()  # before anything is created: a refused path leaves nothing behind
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self._refuse(f"a writable location ({exc.strerror or exc})")
        self._acquire()
        try:
            self.check()  # again, now that no other run can change the folder
            for stale in self._stale_staging():
                _remove_tree(stale)  # agvtrack's or empty, and its run is dead: we hold the lock
            try:
                self.partial.mkdir()
                mark_run_folder(self.partial, self.command)
            except OSError as exc:
                _remove_tree(self.partial)
                self._refuse(f"a writable location ({exc.strerror or exc})")
        except BaseException:
            self._release()
            raise
        return self.partial

    def __exit__(self, exc_type, exc, tb) -> None:  # noqa: ANN001
        try:
            if exc_type is None:
                self._finish()
            else:
                self._fail(exc_type, exc)
        finally:
            self._release()

    def _nothing_written(self) -> bool:
        try:
            return [entry.name for entry in self.partial.iterdir()] == [RUN_MANIFEST]
        except OSError:
            return False

    def _finish(self) -> None:
        if self.path.exists():
            if not (is_run_folder(self.path) or _is_empty_folder(self.path)):
                # something else appeared while the run worked: keep both
                os.replace(self.partial, self.failed)
                self._refuse("a folder nothing else writes to while the run works")
            os.replace(self.path, self.aside)
            os.replace(self.partial, self.path)
            _remove_tree(self.aside)
        else:
            os.replace(self.partial, self.path)
        if is_run_folder(self.failed):
            _remove_tree(self.failed)

    def _fail(self, exc_type: type[BaseException], exc: BaseException | None) -> None:
        from agvtrack.errors import ConfigError

        if issubclass(exc_type, ConfigError | ModelFileError) and self._nothing_written():
            # a bad option or input file found inside the block: nothing began, nothing to keep
            _remove_tree(self.partial)
            return
        message = "interrupted (Ctrl-C)" if exc_type is KeyboardInterrupt else str(exc)
        try:
            (self.partial / "FAILED.txt").write_text(
                f"{exc_type.__name__}: {message}\n", encoding="utf-8"
            )
        except OSError:
            pass  # a full disk: the folder's name still says it failed
        if self.failed.exists():
            _remove_tree(self.failed)  # ours or empty: checked on entry
        os.replace(self.partial, self.failed)
