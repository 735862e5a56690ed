"""Levenberg–Marquardt network training: agvtrack against torch-levenberg-marquardt and SciPy.

Problem (docs/training.md): a 3-7-1 tansig/purelin network, 4000 samples of
``y = sin x1 + 0.5·x2·x3`` (data seed 0), all 4000 used for training (no validation stop), in
three configurations: x ∈ [−1, 1]³ to MSE 1e-5, the same to 1e-7, x ∈ [−2, 2]³ to 1e-5.
For each of 5 seeds every solver starts from the SAME weights (agvtrack's Nguyen–Widrow
initialisation of ``MLP([3, 7, 1], seed=s)``, copied into the torch model) and sees the same
mapminmax-processed inputs; every solver's residuals are errors in ORIGINAL target units, so the
MSE is MATLAB's default ``mse`` for all of them. The final MSE of every run is recomputed with
``MLP.performance`` from the solver's own final weights.

Solvers (one epoch = one Jacobian):

* ``agvtrack trainlm`` — ``agvtrack.nn.train(algorithm="lm")`` with MATLAB ``trainlm``
  defaults (μ = 1e-3, ×0.1 / ×10, min_grad 1e-7).
* ``agvtrack LM delayed+geodesic`` — ``agvtrack.nn.train(algorithm="lm",
  damping="delayed", geodesic=True)``: delayed-gratification damping (μ ÷3 on accept, ×2 on
  reject) and Transtrum's geodesic acceleration (h = 0.1, α = 0.75), the same stop tests.
* ``torch-levenberg-marquardt`` — ``LevenbergMarquardtModule`` with its defaults
  (standard damping 1e-3, ×0.1 / ×10, QR solve, vmap/jacrev Jacobian), float64.
* ``scipy least_squares(lm)`` — MINPACK ``lmder`` with the same analytic Jacobian,
  ``ftol = xtol = gtol = 1e-15`` so that only the goal stops it.

Every solver stops at the first iterate with MSE <= goal or after ``--cap`` epochs. Threads:
OPENBLAS/OMP/MKL_NUM_THREADS = 1 and ``torch.set_num_threads(1)`` for all.

Per-epoch cost: "ms / epoch" is the wall time of the whole solver call divided by its epochs,
so it includes one-time work (for agvtrack: copying and checking the network and data, the
processing, the initial evaluation with its Jacobian, the final record). "in-loop cost" (agvtrack
only) divides the time between the record's epoch-0 row and its last row by the epochs: the
epochs alone (trials, probes, one Jacobian and ``JᵀJ`` at each new point, validation/test
evaluation and record keeping), without the one-time work. Both are divided by one Jacobian
(``_jacobian_processed`` of the 4000 samples, its own forward pass included) plus one ``JᵀJ``,
timed back to back in a loop.

Usage::

    python benchmarks/bench_lm_peers.py                 # 3 configurations x 5 seeds
    python benchmarks/bench_lm_peers.py --seeds 2 --cap 100 --json peers.json
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from agvtrack.nn import MLP, train  # noqa: E402

CONFIGS = (
    ("[-1,1]^3 to 1e-5", 1.0, 1e-5),
    ("[-1,1]^3 to 1e-7", 1.0, 1e-7),
    ("[-2,2]^3 to 1e-5", 2.0, 1e-5),
)
OURS = ("agvtrack trainlm", "agvtrack LM delayed+geodesic")
PEERS = ("torch-levenberg-marquardt", "scipy least_squares(lm)")
SAMPLES = 4000


@dataclass
class Run:
    solver: str
    config: str
    seed: int
    reached: bool
    epochs: int
    seconds: float
    final_mse: float
    evals: float  # training-set error evaluations besides the Jacobians (trials, probes)
    # agvtrack only: seconds of the epochs themselves, from the training record (epoch 0 row to
    # the last row): without the set-up, the initial evaluation and the final record
    loop_seconds: float = float("nan")


def make_data(limit: float) -> tuple[np.ndarray, np.ndarray]:
    """4000 samples of y = sin x1 + 0.5 x2 x3 with x uniform in [−limit, limit]³ (seed 0)."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-limit, limit, (SAMPLES, 3))
    return x, np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, 2]


class Problem:
    """Processed data, residuals and analytic Jacobian of one (configuration, seed)."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, seed: int) -> None:
        self.X, self.Y = X, Y
        self.net = MLP([3, 7, 1], ["tansig", "purelin"], seed=seed)
        self.net.configure(X, Y)
        self.x0 = self.net.params.copy()
        self.xp = self.net.process_inputs(X)
        self.tp = self.net.process_targets(Y)[:, 0]
        self.scale = self.net.output_scale("none")  # 1/gain: processed → original units
        self.n = self.tp.size
        self._buf = np.empty((self.n, self.net.n_params))

    def residual(self, theta: np.ndarray) -> np.ndarray:
        """Output − target in original units, shape (4000,)."""
        return self.scale[0] * (self.net._forward(self.xp, theta)[1][-1][:, 0] - self.tp)

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """Analytic d residual / d theta, shape (4000, 36), getwb column order."""
        return self.net._jacobian_processed(self.xp, theta, self.scale, self._buf)[0]

    def mse(self, theta: np.ndarray) -> float:
        """MSE in original target units of the weights ``theta`` (MLP.performance)."""
        net = self.net.copy()
        net.set_params(theta)
        return net.performance(self.X, self.Y)


# --------------------------------------------------------------------------- solvers


def _run_train(pb: Problem, goal: float, cap: int, **options: object) -> tuple:
    net = pb.net.copy()
    trained, rec = train(
        net,
        pb.X,
        pb.Y,
        "lm",
        stop={"epochs": cap, "goal": goal},
        division={"method": "none"},
        options=options,
    )
    evals = float(rec.extra["nfev"][-1])
    loop = float(rec.time[-1] - rec.time[0])
    reached = rec.stop == "Performance goal met."
    return reached, rec.num_epochs, trained.params.copy(), evals, loop


def run_trainlm(pb: Problem, goal: float, cap: int) -> tuple:
    return _run_train(pb, goal, cap)


def run_geodesic(pb: Problem, goal: float, cap: int) -> tuple:
    return _run_train(pb, goal, cap, damping="delayed", geodesic=True)


class _Stop(Exception):
    pass


def run_scipy(pb: Problem, goal: float, cap: int) -> tuple[bool, int, np.ndarray]:
    state = {"njev": 0, "x": pb.x0.copy(), "reached": False}

    def fun(theta: np.ndarray) -> np.ndarray:
        r = pb.residual(theta)
        if float(r @ r) / pb.n <= goal:
            state["x"], state["reached"] = theta.copy(), True
            raise _Stop
        return r

    def jac(theta: np.ndarray) -> np.ndarray:
        if state["njev"] >= cap:
            state["x"] = theta.copy()
            raise _Stop
        state["njev"] += 1
        return pb.jacobian(theta)

    try:
        res = least_squares(
            fun,
            pb.x0.copy(),
            jac,
            method="lm",
            ftol=1e-15,
            xtol=1e-15,
            gtol=1e-15,
            max_nfev=100 * cap,
        )
        state["x"] = res.x
    except _Stop:
        pass
    return bool(state["reached"]), int(state["njev"]), state["x"], float("nan")


class TorchPeer:
    """torch-levenberg-marquardt on the same processed data, weights and target units."""

    def __init__(self) -> None:
        import torch
        import torch_levenberg_marquardt as tlm

        torch.set_num_threads(1)
        self.torch, self.tlm = torch, tlm

    def model(self, pb: Problem):  # noqa: ANN201
        torch = self.torch
        (w1, w2), (b1, b2) = pb.net.unpack(pb.x0)
        scale = float(pb.scale[0])

        class Net(torch.nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.hidden = torch.nn.Linear(3, 7, dtype=torch.float64)
                self.out = torch.nn.Linear(7, 1, dtype=torch.float64)

            def forward(self, x):  # noqa: ANN001, ANN202
                return self.out(torch.tanh(self.hidden(x))) * scale

        net = Net()
        with torch.no_grad():
            net.hidden.weight.copy_(torch.from_numpy(w1))
            net.hidden.bias.copy_(torch.from_numpy(b1))
            net.out.weight.copy_(torch.from_numpy(w2))
            net.out.bias.copy_(torch.from_numpy(b2))
        return net

    def params(self, pb: Problem, net) -> np.ndarray:  # noqa: ANN001
        theta = np.zeros_like(pb.x0)
        (w1, w2), (b1, b2) = pb.net.unpack(theta)
        w1[...] = net.hidden.weight.detach().numpy()
        b1[...] = net.hidden.bias.detach().numpy()
        w2[...] = net.out.weight.detach().numpy()
        b2[...] = net.out.bias.detach().numpy()
        return theta

    def inputs(self, pb: Problem):  # noqa: ANN201
        torch = self.torch
        return torch.from_numpy(pb.xp.copy()), torch.from_numpy((pb.tp * pb.scale[0])[:, None])

    def run(self, pb: Problem, goal: float, cap: int) -> tuple[bool, int, np.ndarray]:
        xt, yt = self.inputs(pb)
        net = self.model(pb)
        module = self.tlm.training.LevenbergMarquardtModule(net)
        reached, epochs = False, 0
        for epochs in range(1, cap + 1):  # noqa: B007
            _, loss, stop, _ = module.training_step(xt, yt)
            if float(loss) <= goal:
                reached = True
                break
            if stop:
                break
        return reached, epochs, self.params(pb, net), float("nan")


# --------------------------------------------------------------------------- measurement


def epoch_reference(pb: Problem, repeats: int = 300) -> tuple[float, float]:
    """Median seconds of one Jacobian (4000 × 36) and of one JᵀJ product."""
    tj, tjj = [], []
    theta = pb.x0
    for _ in range(repeats):
        t0 = time.perf_counter()
        jac = pb.jacobian(theta)
        t1 = time.perf_counter()
        _ = jac.T @ jac
        t2 = time.perf_counter()
        tj.append(t1 - t0)
        tjj.append(t2 - t1)
    return float(np.median(tj)), float(np.median(tjj))


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}"


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--cap", type=int, default=500, help="epoch cap of every solver")
    parser.add_argument("--json", default=None, help="also write the runs to this JSON file")
    args = parser.parse_args(argv)

    peer = TorchPeer()
    import torch
    import torch_levenberg_marquardt as tlm

    solvers: dict[str, Callable[[Problem, float, int], tuple]] = {
        "agvtrack trainlm": run_trainlm,
        "agvtrack LM delayed+geodesic": run_geodesic,
        "torch-levenberg-marquardt": peer.run,
        "scipy least_squares(lm)": run_scipy,
    }
    print(f"# {time.strftime('%a %d %b %Y %H:%M:%S %Z')} — {machine()}")
    print(
        f"# Python {platform.python_version()}, NumPy {np.__version__}, SciPy {scipy.__version__}"
        f", torch {torch.__version__} ({torch.get_num_threads()} thread), "
        f"torch-levenberg-marquardt {tlm.__version__}; OPENBLAS_NUM_THREADS=1"
    )

    # warm-up (torch's first vmap/jacrev call compiles), not timed
    X, Y = make_data(1.0)
    warm = Problem(X, Y, 0)
    for fn in solvers.values():
        fn(warm, 1e-3, 3)
    # the same start for every solver: check the initial MSE each one sees
    xt, yt = peer.inputs(warm)
    with torch.no_grad():
        torch_mse = float(((peer.model(warm)(xt) - yt) ** 2).mean())
    ours = warm.net.performance(X, Y)
    r0 = warm.residual(warm.x0)
    print(
        f"# initial MSE seed 0: MLP.performance {ours:.12e}, residuals {r0 @ r0 / r0.size:.12e}, "
        f"torch {torch_mse:.12e}"
    )
    tj, tjj = epoch_reference(warm)
    print(f"# one Jacobian {tj * 1e3:.3f} ms, one JᵀJ {tjj * 1e3:.3f} ms (4000 × 36, median)")

    runs: list[Run] = []
    for label, limit, goal in CONFIGS:
        X, Y = make_data(limit)
        for seed in range(args.seeds):
            pb = Problem(X, Y, seed)
            for name, fn in solvers.items():
                t0 = time.perf_counter()
                reached, epochs, theta, evals, *loop = fn(pb, goal, args.cap)
                seconds = time.perf_counter() - t0
                mse = pb.mse(theta)
                ok = reached and mse <= goal
                runs.append(Run(name, label, seed, ok, epochs, seconds, mse, evals, *loop))
                print(
                    f"  {label}  seed {seed}  {name:<30} {'goal' if reached else 'miss'} "
                    f"{epochs:4d} ep {seconds:7.3f} s  MSE {mse:.3e}  evals {evals:.0f}",
                    flush=True,
                )

    print()
    print(
        "| configuration | solver | seeds at goal | max epochs | median epochs | "
        "median s to goal | ms / epoch | cost / (J + JᵀJ) | in-loop cost / (J + JᵀJ) | "
        "evals / epoch |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    medians: dict[tuple[str, str], float] = {}
    for label, _, _ in CONFIGS:
        for name in solvers:
            sel = [r for r in runs if r.config == label and r.solver == name]
            ok = [r for r in sel if r.reached]
            per_epoch = _median([r.seconds / r.epochs for r in sel if r.epochs > 0])
            in_loop = _median([r.loop_seconds / r.epochs for r in sel if r.epochs > 0])
            in_loop_txt = "—" if not np.isfinite(in_loop) else f"{in_loop / (tj + tjj):.2f}"
            medians[(label, name)] = _median([r.seconds for r in ok]) if ok else float("nan")
            med_ep = _median([r.epochs for r in ok])
            total_ep = sum(r.epochs for r in sel)
            evals = sum(r.evals for r in sel) / total_ep if total_ep else float("nan")
            evals_txt = "—" if not np.isfinite(evals) else f"{evals:.2f}"
            max_ep = max(r.epochs for r in ok) if len(ok) == len(sel) else f">{args.cap}"
            print(
                f"| {label} | {name} | {len(ok)}/{len(sel)} | {max_ep} | "
                f"{med_ep:.0f} | {medians[(label, name)]:.3f} | {per_epoch * 1e3:.2f} | "
                f"{per_epoch / (tj + tjj):.2f} | {in_loop_txt} | {evals_txt} |"
            )
    print()
    print("| configuration | ours | ours / torch-lm | ours / scipy | ours / fastest peer |")
    print("|---|---|---|---|---|")
    for label, _, _ in CONFIGS:
        for name in OURS:
            ratios = [medians[(label, name)] / medians[(label, p)] for p in PEERS]
            fastest = float(np.nanmin([medians[(label, p)] for p in PEERS]))
            print(
                f"| {label} | {name} | {ratios[0]:.2f} | {ratios[1]:.2f} | "
                f"{medians[(label, name)] / fastest:.2f} |"
            )
    print(
        f"\nmedians over the seeds that reached the goal; NaN where none did. Epoch cap {args.cap}."
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(
                {"runs": [asdict(r) for r in runs], "jacobian_s": tj, "jtj_s": tjj},
                handle,
                indent=1,
            )


if __name__ == "__main__":
    main()
