"""NIST StRD nonlinear regression scores of agvtrack's Levenberg–Marquardt, beside MINPACK.

Prints a Markdown table of the LRE (matching digits of the worst parameter, capped at 11) for
every problem from Start 1 and Start 2, with the solver's own finite-difference Jacobian and
with the analytic one, for the solver's defaults (Nielsen damping, Marquardt scaling, geodesic
acceleration) and for MATLAB ``trainlm``'s iteration (``**TRAINLM``: its μ rule, no scaling, no
acceleration), and the same for ``scipy.optimize.least_squares(method="lm")`` (MINPACK) with its
default forward-difference Jacobian and with the analytic one.

Usage::

    /work/venv/bin/python benchmarks/nist_table.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from nist_strd import MGH10, load_all, lre  # noqa: E402

from agvtrack.optim import TRAINLM, levenberg_marquardt  # noqa: E402

PASS = 4.0

SOLVERS = {
    "default": ("ours", {}),
    "trainlm": ("ours", TRAINLM),
    "MINPACK": ("scipy", {}),
}


def solve(kind: str, options: dict, problem, start: np.ndarray, analytic: bool):
    """Return (worst-parameter LRE, residual evaluations, seconds)."""
    jac = problem.jacobian if analytic else None
    t0 = time.perf_counter()
    if kind == "ours":
        result = levenberg_marquardt(problem.residual, start, jac, **options)
        x, nfev = result.x, result.nfev
    else:
        with np.errstate(over="ignore", invalid="ignore"):
            result = least_squares(
                problem.residual,
                start,
                jac=jac if analytic else "2-point",
                method="lm",
                ftol=1e-15,
                xtol=1e-15,
                gtol=1e-15,
                max_nfev=100_000,
            )
        x, nfev = result.x, result.nfev
    seconds = time.perf_counter() - t0
    return float(lre(x, problem.certified).min()), nfev, seconds


def main() -> None:
    problems = [*load_all(), MGH10]  # MGH10 transcribed (see tests/nist_strd.py)
    columns = [
        (label, jac_name, start_index)
        for label in SOLVERS
        for jac_name in ("FD", "analytic")
        for start_index in (1, 2)
    ]
    scores = {c: [] for c in columns}
    totals = {c: [0, 0.0] for c in columns}
    for problem in problems:
        for label, jac_name, start_index in columns:
            kind, options = SOLVERS[label]
            start = problem.start1 if start_index == 1 else problem.start2
            score, nfev, seconds = solve(kind, options, problem, start, jac_name == "analytic")
            scores[(label, jac_name, start_index)].append(score)
            totals[(label, jac_name, start_index)][0] += nfev
            totals[(label, jac_name, start_index)][1] += seconds

    header = "| problem | " + " | ".join(f"{lab} {jn} S{s}" for lab, jn, s in columns) + " |"
    print(header)
    print("|---|" + "---:|" * len(columns))
    for i, problem in enumerate(problems):
        cells = []
        for c in columns:
            value = scores[c][i]
            cells.append(f"{value:.1f}" if value >= PASS else f"**{value:.1f}**")
        print(f"| {problem.name} | " + " | ".join(cells) + " |")
    passed = [f"{sum(v >= PASS for v in scores[c])}/{len(problems)}" for c in columns]
    print("| LRE >= 4 | " + " | ".join(passed) + " |")
    print("| total nfev | " + " | ".join(str(totals[c][0]) for c in columns) + " |")
    print("| total time [s] | " + " | ".join(f"{totals[c][1]:.2f}" for c in columns) + " |")


if __name__ == "__main__":
    main()
