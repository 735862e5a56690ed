"""The compiled networks' forward pass sums every output's net input as one running sum over the
inputs in their order (the neural and nn_tracker laws): advancing the outputs' sums together
must give the bits of summing them one output after the other."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from agvtrack.sim import _loops


@njit
def _one_output_at_a_time(ints, layers, weights, w_off, buf_a, buf_b):
    """The forward pass as the loops computed it before: each output's sum finished before the
    next output's starts."""
    src = buf_a
    dst = buf_b
    off = w_off
    for layer in range(ints[layers]):
        q = layers + 1 + 3 * layer
        n_out = ints[q]
        n_in = ints[q + 1]
        code = ints[q + 2]
        w = off + n_out
        for o in range(n_out):
            acc = 0.0
            for i in range(n_in):
                acc += src[i] * weights[w + i * n_out + o]
            dst[o] = _loops._transfer(code, acc + weights[off + o])
        off += n_out * (n_in + 1)
        src, dst = dst, src
    return src


def _network(rng: np.random.Generator):
    """Random layer sizes and transfer codes in the loops' layout, weights of every scale."""
    n_layers = int(rng.integers(1, 4))
    sizes = [int(rng.integers(1, 12)) for _ in range(n_layers + 1)]
    codes = list(_loops.TRANSFER_CODES.values())
    ints = [n_layers]
    for layer in range(n_layers):
        ints += [sizes[layer + 1], sizes[layer], codes[int(rng.integers(len(codes)))]]
    count = sum(sizes[k + 1] * (sizes[k] + 1) for k in range(n_layers))
    weights = rng.normal(size=count) * 10.0 ** rng.integers(-8, 4, size=count)
    weights[rng.random(count) < 0.1] = -0.0
    offset = int(rng.integers(0, 5))
    table = np.concatenate((rng.normal(size=offset), weights))
    inputs = rng.normal(size=sizes[0]) * 10.0 ** rng.integers(-6, 3, size=sizes[0])
    inputs[rng.random(sizes[0]) < 0.1] = 0.0
    return np.asarray(ints, dtype=np.int64), table, offset, inputs, max(sizes)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_outputs_summed_together_give_the_bits_of_one_at_a_time(seed):
    rng = np.random.default_rng(seed)
    for _ in range(300):
        ints, table, offset, inputs, width = _network(rng)
        results = []
        for forward in (_loops._network, _one_output_at_a_time):
            buffer = np.full(2 * width, np.nan)
            buffer[: inputs.size] = inputs
            out = forward(ints, 0, table, offset, buffer[:width], buffer[width:])
            results.append(out[: ints[1 + 3 * (ints[0] - 1)]].tobytes())
        assert results[0] == results[1], ints
