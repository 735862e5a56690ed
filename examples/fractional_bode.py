"""Bode plot of s^0.5 and its Oustaloup realisations, with the error against the ideal.

Writes ``--out`` (default ``runs/examples/oustaloup_bode.png``); the figure in docs/ is made
with::

    python examples/fractional_bode.py --out docs/figures/oustaloup_bode.png
"""

from __future__ import annotations

import argparse

import numpy as np

from agvtrack.fractional import discretize, fractional_power_response, oustaloup
from agvtrack.report.figures import save_figure
from agvtrack.report.fractional_plots import bode_plot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="runs/examples/oustaloup_bode.png")
    args = parser.parse_args()
    w = np.logspace(-4, np.log10(300.0), 500)
    fig = bode_plot(
        w,
        fractional_power_response(0.5, w),
        {
            "Oustaloup N=5": oustaloup(0.5),
            "refined Oustaloup": oustaloup(0.5, refined=True),
            "Tustin, 10 ms": discretize(oustaloup(0.5), 0.01, method="tustin"),
            "matched, 10 ms": discretize(oustaloup(0.5), 0.01, method="matched"),
        },
        band=(1e-3, 1e3),
    )
    print(save_figure(fig, args.out))


if __name__ == "__main__":
    main()
