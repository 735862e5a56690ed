"""BLAS thread pinning for the small-matrix hot loops (results independent of the environment).

OpenBLAS splits a matrix product over its threads and sums the parts in an order that depends on
how many there are, so ``JᵀJ`` computed with ``OPENBLAS_NUM_THREADS=2`` can differ in the last
bit from the same product with one thread; on a busy machine the thread hand-off also costs more
than the small products themselves. The least-squares loops therefore run inside
:func:`blas_threads` with one thread unless the caller asks for more.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from agvtrack.errors import ConfigError

__all__ = ["blas_threads", "check_threads"]

_controller: Any = None


def check_threads(value: Any, field: str = "threads") -> int | None:
    """Validate a thread option: an integer >= 1, or ``None`` (leave the environment's setting)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(field, value, "an integer >= 1, or None for the environment's setting")
    return int(value)


@contextlib.contextmanager
def blas_threads(threads: int | None) -> Iterator[None]:
    """Run the block with the BLAS libraries limited to ``threads`` threads.

    Parameters
    ----------
    threads : int or None
        Thread count (1: bit-identical results whatever ``OPENBLAS_NUM_THREADS`` is); ``None``
        leaves the libraries as they are.

    Notes
    -----
    Uses ``threadpoolctl``; the controller that finds the loaded BLAS libraries (NumPy's and
    SciPy's own OpenBLAS) is built once, on first use, and entering the limit costs about 15 µs.
    """
    threads = check_threads(threads)
    if threads is None:
        yield
        return
    global _controller
    if _controller is None:
        import numpy  # noqa: F401  (the libraries must be loaded before they are looked up)
        import scipy.linalg  # noqa: F401
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    with _controller.limit(limits=threads, user_api="blas"):
        yield
