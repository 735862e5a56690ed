"""Exceptions raised at agvtrack's boundaries.

Every error a user can trigger through a configuration file, the command line or the public API
derives from :class:`AgvtrackError`, so callers can catch them in one place, and each message
names the offending field, the value received and what is allowed.
"""

from __future__ import annotations


class AgvtrackError(Exception):
    """Base class of all errors raised by agvtrack."""


class ConfigError(AgvtrackError, ValueError):
    """An invalid parameter, option or configuration value.

    Parameters
    ----------
    field : str
        Dotted name of the offending field (``"vehicle.mass"``).
    value : object
        The value that was received.
    allowed : str
        What would have been accepted (``"a finite number > 0"``).
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field}: got {value!r}; expected {allowed}")


class SimulationDiverged(AgvtrackError, RuntimeError):
    """A closed-loop simulation produced a non-finite or out-of-bounds state.

    Parameters
    ----------
    time : float
        Simulated time of the first bad sample [s].
    batch_index : int
        Index of the first batch member that diverged.
    detail : str
        What was detected (``"non-finite state"``, ``"|v| > 1e4"``).
    """

    def __init__(self, time: float, batch_index: int, detail: str) -> None:
        self.time = time
        self.batch_index = batch_index
        self.detail = detail
        super().__init__(
            f"simulation diverged at t = {time:.4g} s in batch member {batch_index}: {detail}"
        )


class ModelFileError(AgvtrackError, ValueError):
    """A saved model or run file is malformed, of another schema version, or of another kind."""


class DistributedError(AgvtrackError, RuntimeError):
    """A distributed run lost its dask scheduler or all its workers (finished work is kept)."""
