"""Compile exported C with the system compiler and call it through ctypes (tests only)."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def compiler() -> str:
    """Path of ``cc`` (or ``gcc``/``clang``); skips the test when there is none."""
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no C compiler (cc, gcc or clang) on PATH")


def build(folder: Path, sources: list[Path], lib_name: str) -> ctypes.CDLL:
    """Compile ``sources`` into a shared library with the strict flags and load it."""
    out = folder / f"lib{lib_name}.so"
    cmd = [compiler(), *CFLAGS, "-shared", "-fPIC", *map(str, sources), "-o", str(out), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, f"{' '.join(cmd)}\n{done.stderr}"
    return ctypes.CDLL(str(out))


def _ptr(arr: np.ndarray):
    return arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def network_function(folder: Path, name: str):
    """``f(X (P, n_in)) -> Y (P, n_out)`` calling the exported ``void NAME(x, y)`` per row."""
    lib = build(folder, [folder / f"{name}.c"], name)
    fn = getattr(lib, name)
    fn.restype = None

    def call(X: np.ndarray, n_out: int) -> np.ndarray:
        X = np.ascontiguousarray(X, dtype=float)
        Y = np.empty((X.shape[0], n_out))
        for p in range(X.shape[0]):
            row = np.ascontiguousarray(X[p])
            out = np.empty(n_out)
            fn(_ptr(row), _ptr(out))
            Y[p] = out
        return Y

    return call


DRIVER = """
#include "{name}.h"

/* Reset, then step through n samples; with actuator_limit > 0 the outputs clipped to
   +-actuator_limit are fed back after each step, as an actuator would. */
long {name}_run(long n, const double *inputs, double actuator_limit, double *outputs)
{{
    static {name}_state s;
    long k;
    int i;
    {name}_reset(&s);
    for (k = 0; k < n; ++k) {{
        double applied[2];
        if ({name}_step(&s, inputs + 4 * k, outputs + 2 * k) != 0) return k;
        if (actuator_limit > 0.0) {{
            for (i = 0; i < 2; ++i) {{
                double u = outputs[2 * k + i];
                applied[i] = u < -actuator_limit ? -actuator_limit
                                                 : (u > actuator_limit ? actuator_limit : u);
            }}
            {name}_applied(&s, applied);
        }}
    }}
    return n;
}}
"""


def controller_runner(folder: Path, name: str):
    """``run(inputs (T, 4), actuator_limit) -> (outputs (T, 2), steps done)``."""
    driver = folder / f"{name}_driver.c"
    driver.write_text(DRIVER.format(name=name))
    lib = build(folder, [folder / f"{name}.c", driver], name)
    fn = getattr(lib, f"{name}_run")
    fn.restype = ctypes.c_long
    fn.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p]

    def run(inputs: np.ndarray, actuator_limit: float | None) -> tuple[np.ndarray, int]:
        inputs = np.ascontiguousarray(inputs, dtype=float)
        outputs = np.full((inputs.shape[0], 2), np.nan)
        limit = 0.0 if actuator_limit is None else float(actuator_limit)
        done = fn(inputs.shape[0], inputs.ctypes.data, limit, outputs.ctypes.data)
        return outputs, int(done)

    return run
