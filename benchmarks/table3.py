"""The paper's Table 3 as numbers: stability and speed of the training algorithms.

The paper (Section 4, Table 3) rates back-propagation stable but slow, Newton and Gauss–Newton
fast but unstable, and Levenberg–Marquardt stable and fast. This script measures that on the
benchmark problem of docs/training.md: a 3-7-1 tansig/purelin network, 4000 samples of
``y = sin x1 + 0.5·x2·x3`` with x ∈ [−1, 1]³ (data seed 0), all used for training
(``division="none"``: only the goal, the epoch cap or a failure stops a run), goal MSE 1e-5 in
original target units, 10 seeds of the Nguyen–Widrow initial weights (the same weights for every
algorithm). Epoch caps: 1000 for the second-order methods (lm, br, gauss-newton, newton), 20000
for the first-order ones (gd, gdx, adam). Options are ``agvtrack.nn.train``'s defaults (MATLAB's)
except Adam's learning rate, 0.01 (the default 1e-3 is ten times slower here). Threads:
OPENBLAS_NUM_THREADS = 1.

Usage::

    python benchmarks/table3.py --out docs/figures          # writes docs/table3.md too
    python benchmarks/table3.py --seeds 3 --gd-cap 2000     # quicker look
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import collections  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from agvtrack.io import atomic_write_text  # noqa: E402
from agvtrack.nn import MLP, train  # noqa: E402
from agvtrack.report.figures import save_figure  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GOAL = 1e-5
#: name, MATLAB function, the paper's verdict, first order?, extra train() options
ALGORITHMS = (
    ("gd", "traingd (BP)", "stable, slow", True, {}),
    ("gdx", "traingdx", "(extra)", True, {}),
    ("adam", "—", "(extra)", True, {"lr": 0.01}),
    ("newton", "—", "unstable, fast", False, {}),
    ("gauss-newton", "—", "unstable, fast", False, {}),
    ("lm", "trainlm", "stable, fast", False, {}),
    ("br", "trainbr", "(extra)", False, {}),
)


def make_data() -> tuple[np.ndarray, np.ndarray]:
    """4000 samples of y = sin x1 + 0.5 x2 x3, x uniform in [−1, 1]³ (seed 0)."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, (4000, 3))
    return x, np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, 2]


def _fmt_time(seconds: float) -> str:
    return "—" if not np.isfinite(seconds) else f"{seconds:.3g}"


def run(seeds: int, so_cap: int, fo_cap: int) -> tuple[list[dict], dict]:
    """Train every algorithm from every seed; return per-run rows and seed-0 records."""
    X, Y = make_data()
    rows, curves = [], {}
    for name, _, _, first_order, options in ALGORITHMS:
        cap = fo_cap if first_order else so_cap
        for seed in range(seeds):
            net = MLP([3, 7, 1], ["tansig", "purelin"], seed=seed)
            t0 = time.perf_counter()
            _, rec = train(
                net,
                X,
                Y,
                name,
                stop={"epochs": cap, "goal": GOAL},
                division={"method": "none"},
                options=options,
            )
            wall = time.perf_counter() - t0
            reached = rec.stop == "Performance goal met."
            rows.append(
                {
                    "algorithm": name,
                    "seed": seed,
                    "cap": cap,
                    "reached": reached,
                    "epochs": rec.num_epochs,
                    "seconds": wall,
                    "best_mse": rec.best_perf,
                    "stop": rec.stop,
                }
            )
            if seed == 0:
                curves[name] = rec
            print(
                f"  {name:<13} seed {seed}  {rec.stop:<26} {rec.num_epochs:6d} ep "
                f"{wall:8.3f} s  MSE {rec.best_perf:.3e}",
                flush=True,
            )
    return rows, curves


def table(rows: list[dict]) -> str:
    """Markdown table of the runs, one line per algorithm."""
    lines = [
        "| algorithm | MATLAB | paper's Table 3 | epoch cap | runs reaching 1e-5 | "
        "median epochs to goal | median s to goal | median final MSE | final MSE range | "
        "stops |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, matlab, verdict, _, _ in ALGORITHMS:
        sel = [r for r in rows if r["algorithm"] == name]
        ok = [r for r in sel if r["reached"]]
        ep = f"{np.median([r['epochs'] for r in ok]):.0f}" if ok else "—"
        sec = _fmt_time(float(np.median([r["seconds"] for r in ok]))) if ok else "—"
        mses = np.array([r["best_mse"] for r in sel])
        stops = collections.Counter(r["stop"].rstrip(".") for r in sel)
        stop_text = ", ".join(f"{k} ×{v}" for k, v in stops.most_common())
        lines.append(
            f"| `{name}` | {matlab} | {verdict} | {sel[0]['cap']} | {len(ok)}/{len(sel)} | {ep} | "
            f"{sec} | {np.median(mses):.2e} | {mses.min():.1e} – {mses.max():.1e} | "
            f"{stop_text} |"
        )
    return "\n".join(lines)


def figure(curves: dict, path: Path) -> Path:
    """MSE against epoch and against time, seed 0 of every algorithm."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12.5, 4.8), sharey=True)
    for index, (name, _, _, _, _) in enumerate(ALGORITHMS):
        rec = curves[name]
        perf = np.where(np.isfinite(rec.perf), rec.perf, np.nan)
        style = {"color": f"C{index}", "linewidth": 1.6, "label": name}
        axes[0].plot(np.maximum(rec.epoch, 0.8), perf, **style)
        axes[1].plot(np.maximum(rec.time, 1e-4), perf, **style)
        if rec.stop != "Performance goal met." and rec.stop != "Maximum epoch reached.":
            axes[0].plot(rec.epoch[-1], perf[-1], "x", color=f"C{index}", markersize=8)
            axes[1].plot(max(rec.time[-1], 1e-4), perf[-1], "x", color=f"C{index}", markersize=8)
    for ax in axes:
        ax.axhline(GOAL, color="black", linestyle="--", linewidth=1.0, label="goal 1e-5")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.25)
    axes[0].set_xlabel("epoch")
    axes[1].set_xlabel("time [s]")
    axes[0].set_ylabel("training MSE (original units)")
    axes[0].set_title("MSE against epoch (seed 0; × = stopped by failure)")
    axes[1].set_title("MSE against time (seed 0)")
    axes[1].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"), help="figure folder")
    parser.add_argument("--doc", default=str(ROOT / "docs" / "table3.md"), help="Markdown file")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--cap", type=int, default=1000, help="epoch cap, second-order methods")
    parser.add_argument("--gd-cap", type=int, default=20000, help="epoch cap, first-order")
    args = parser.parse_args(argv)

    started = time.strftime("%a %d %b %Y %H:%M %Z")
    t0 = time.perf_counter()
    rows, curves = run(args.seeds, args.cap, args.gd_cap)
    total = time.perf_counter() - t0
    fig_path = figure(curves, Path(args.out) / "table3.png")
    doc = Path(args.doc)
    link = os.path.relpath(fig_path, doc.parent)
    text = table(rows)
    print()
    print(text)
    body = f"""# Table 3, measured

The paper's Table 3 rates the training algorithms qualitatively: back-propagation (gradient
descent) stable but slow, Newton and Gauss–Newton fast but unstable, Levenberg–Marquardt stable
and fast. Here are the numbers on the benchmark problem: a 3-7-1 tansig/purelin network, 4000
samples of `y = sin x1 + 0.5·x2·x3`, x ∈ [−1, 1]³, all used for training (no validation stop),
goal MSE 1e-5 in original target units, {args.seeds} seeds of the Nguyen–Widrow initial weights
(the same for every algorithm), `agvtrack.nn.train` with MATLAB's default options (Adam: lr 0.01).
A run "reaches" the goal when it stops with `Performance goal met.`; epochs and seconds are
medians over the runs that reached it; the final MSE is that of the returned network (the best
epoch), over all runs. Newton uses the exact Hessian of the MSE (central differences of the
analytic gradient, 72 back-propagations per epoch), Gauss–Newton `JᵀJ`; both take every step
unguarded, as the paper's equations do.

Measured {started} on {platform.machine()} ({os.cpu_count()} cores), Python
{platform.python_version()}, NumPy {np.__version__}, OPENBLAS_NUM_THREADS=1; total run time
{total:.0f} s. Command: `python benchmarks/table3.py --out docs/figures`.

{text}

![MSE against epoch and time]({link})

"""
    atomic_write_text(doc, body + (READING.strip() + "\n"))
    print(f"\nwrote {fig_path} and {doc} ({total:.0f} s)")


READING = """
How to read it: a "stable" algorithm keeps the MSE from jumping up (lm and br reject every
step that raises it, gdx every step that raises it by more than 4 %, gd takes small fixed
steps; Adam oscillates near the end, see the figure); an "unstable" one takes every step
(newton, gauss-newton) and may jump to a far worse point or stop on a singular system or on a
stationary point that is not a useful minimum. "Fast" is the
epochs and seconds to the goal. The discussion of the measured numbers is in the section
"Table 3, measured" of [benchmarks.md](benchmarks.md).
"""

if __name__ == "__main__":
    main()
