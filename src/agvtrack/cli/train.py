"""``agvtrack train``: fit an MLP to columns of a CSV file, as MATLAB ``fitnet`` + ``train``.

The run folder receives ``network.json`` (:meth:`agvtrack.nn.MLP.save`), ``record.json`` (the
:class:`~agvtrack.nn.TrainingRecord`), ``summary.json`` and the four training figures of
:func:`agvtrack.report.training_plots.save_training_figures`.

``examples/data.csv`` is a small data set to try it on (the README's example): 200 samples of
``y = sin(x1) + 0.5·x2·x3`` for ``x1, x2, x3`` uniform in [-1, 1].
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from agvtrack.cli import _choices
from agvtrack.cli.app import app, console, friendly_errors, stdout
from agvtrack.cli.options import Force, OutFolder, count_option, option, seed_option
from agvtrack.errors import ConfigError

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "MAX_EPOCHS",
    "MAX_HIDDEN",
    "parse_hidden",
    "parse_names",
    "read_columns",
    "train_command",
]

#: Largest --epochs.
MAX_EPOCHS = 10_000_000
#: Largest size of one hidden layer (--hidden), and most hidden layers.
MAX_HIDDEN = 10_000
MAX_HIDDEN_LAYERS = 100


def parse_names(field: str, text: str) -> list[str]:
    """Comma-separated names → list (blank entries refused)."""
    names = [part.strip() for part in str(text).split(",")]
    if not names or any(not name for name in names):
        raise ConfigError(field, text, "comma-separated column names, e.g. x1,x2,x3")
    return names


def parse_hidden(values: list[str] | None) -> list[int]:
    """``--hidden`` values (each an integer or a comma list) → hidden layer sizes.

    ``None`` gives ``[10]``, ``fitnet``'s default.
    """
    if not values:
        return [10]
    allowed = (
        f"positive integers <= {MAX_HIDDEN}, at most {MAX_HIDDEN_LAYERS} layers, e.g. "
        "--hidden 7, --hidden 7 --hidden 5 or --hidden 7,5"
    )
    sizes: list[int] = []
    for value in values:
        for part in str(value).split(","):
            part = part.strip()
            try:
                size = int(part)
            except ValueError:
                raise ConfigError("--hidden", value, allowed) from None
            if not 1 <= size <= MAX_HIDDEN:
                raise ConfigError("--hidden", value, allowed)
            sizes.append(size)
    if len(sizes) > MAX_HIDDEN_LAYERS:
        raise ConfigError("--hidden", ",".join(map(str, sizes[:5])) + ",...", allowed)
    return sizes


def read_columns(
    path: Path, inputs: list[str], targets: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Read the named numeric columns of a CSV file with a header row.

    Parameters
    ----------
    path : Path
        CSV file; first row = column names, then one sample per row.
    inputs, targets : list of str
        Column names of the network's inputs and targets.

    Returns
    -------
    (X, Y) : (ndarray of shape (P, len(inputs)), ndarray of shape (P, len(targets)))

    Raises
    ------
    ConfigError
        Missing file, no header or no data rows, an unknown column (the available ones are
        listed), a row of the wrong length, or a value that is not a finite number (its row
        and column are named).
    """
    import numpy as np

    from agvtrack.io import MAX_FILE_BYTES, check_path_length, plan_table_memory, read_limited

    path = check_path_length("--data", path)

    def refuse(reason: str) -> ConfigError:
        return ConfigError("--data", str(path), reason.replace("file", "CSV file", 1))

    content = read_limited(
        path, MAX_FILE_BYTES["csv"], refuse, planned=plan_table_memory("--data", str(path))
    )
    try:
        text = content.decode("utf-8-sig")
        # skipinitialspace: `a, "b c"` is the quoted field `b c`, not ` "b c"`
        reader = csv.reader(io.StringIO(text, newline=""), skipinitialspace=True)
        rows = [row for row in reader if any(cell.strip() for cell in row)]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError("--data", str(path), f"a readable UTF-8 CSV file ({exc})") from None
    if not rows:
        raise ConfigError("--data", str(path), "a CSV file with a header row of column names")
    header = [name.strip() for name in rows[0]]
    body = rows[1:]
    if not body:
        raise ConfigError("--data", str(path), "a CSV file with at least one data row")
    available = ", ".join(header)
    for field, names in (("--inputs", inputs), ("--targets", targets)):
        for name in names:
            if name not in header:
                raise ConfigError(field, name, f"a column of {path.name}: {available}")
    both = set(inputs) & set(targets)
    if both:
        raise ConfigError("--targets", ",".join(sorted(both)), "columns that are not inputs")
    wanted = [header.index(name) for name in inputs + targets]
    data = np.empty((len(body), len(wanted)))
    for i, row in enumerate(body, start=1):
        if len(row) != len(header):
            raise ConfigError(
                f"--data (row {i})", f"{len(row)} fields", f"{len(header)} fields as the header"
            )
        for j, col in enumerate(wanted):
            cell = row[col].strip()
            try:
                value = float(cell)
            except ValueError:
                value = math.nan
                ok = False
            else:
                ok = math.isfinite(value)
            if not ok:
                raise ConfigError(
                    f"--data (row {i}, column {header[col]!r})", cell, "a finite number"
                )
            data[i - 1, j] = value
    n_in = len(inputs)
    return data[:, :n_in], data[:, n_in:]


@app.command("train")
@friendly_errors
def train_command(
    data: Annotated[Path, option("CSV file with a header row.")],
    inputs: Annotated[str, option("Input columns, comma-separated (x1,x2,x3).")],
    targets: Annotated[str, option("Target columns, comma-separated.")],
    hidden: Annotated[
        list[str] | None, option("Hidden layer size; repeat or comma-separate for several (7,5).")
    ] = None,
    transfer: Annotated[
        str | None,
        option(
            "Transfer function per layer, comma-separated "
            f"({', '.join(_choices.TRANSFER_FUNCTIONS)}); default tansig hidden, purelin output."
        ),
    ] = None,
    algorithm: Annotated[
        str, option(f"Training algorithm: {', '.join(_choices.TRAINING_ALGORITHMS)}.")
    ] = "lm",
    epochs: Annotated[int, count_option("Maximum number of epochs.", 1, MAX_EPOCHS)] = 1000,
    goal: Annotated[float, option("Performance goal (MSE, target units²).")] = 0.0,
    max_fail: Annotated[
        float | None, option("Validation failures before stopping (6; inf for br).")
    ] = None,
    damping: Annotated[
        str,
        option(
            f"LM damping rule: {', '.join(_choices.DAMPING_RULES)} (matlab = trainlm's ÷10/×10)."
        ),
    ] = "matlab",
    geodesic: Annotated[
        bool, typer.Option("--geodesic/--no-geodesic", help="LM geodesic acceleration.")
    ] = False,
    seed: Annotated[int, seed_option("the initial weights and the division")] = 0,
    out: OutFolder = Path("runs/train"),
    force: Force = False,
) -> None:
    """Train an MLP on CSV columns; write network, record, summary and figures to OUT."""
    from agvtrack import _validate as check
    from agvtrack.io import RunFolder
    from agvtrack.nn import ALGORITHMS, MLP, TRANSFER_FUNCTIONS, Division, LMOptions, Stop, train
    from agvtrack.optim.lm import DAMPING_RULES
    from agvtrack.progress import TRAINING_FIELDS, progress_bar, training_callback

    input_names = parse_names("--inputs", inputs)
    target_names = parse_names("--targets", targets)
    for field, names in (("--inputs", input_names), ("--targets", target_names)):
        repeated = sorted({name for name in names if names.count(name) > 1})
        if repeated:
            raise ConfigError(field, ",".join(repeated), "distinct column names (one was repeated)")
    sizes = parse_hidden(hidden)
    if algorithm not in ALGORITHMS:
        raise ConfigError("--algorithm", algorithm, f"one of {', '.join(ALGORITHMS)}")
    n_layers = len(sizes) + 1
    if transfer is None:
        transfer_names = ["tansig"] * (n_layers - 1) + ["purelin"]
    else:
        transfer_names = parse_names("--transfer", transfer)
        if len(transfer_names) != n_layers:
            raise ConfigError(
                "--transfer",
                transfer,
                f"{n_layers} names (one per hidden layer {sizes} and one for the output)",
            )
        for name in transfer_names:
            if name not in TRANSFER_FUNCTIONS:
                raise ConfigError("--transfer", name, f"one of {', '.join(TRANSFER_FUNCTIONS)}")
    if damping not in DAMPING_RULES:
        raise ConfigError("--damping", damping, f"one of {', '.join(DAMPING_RULES)}")
    if algorithm != "lm" and (damping != "matlab" or geodesic):
        option = "--damping" if damping != "matlab" else "--geodesic"
        raise ConfigError(option, damping if damping != "matlab" else geodesic, "--algorithm lm")
    check.integer("--epochs", epochs, minimum=1, maximum=MAX_EPOCHS)
    check.integer("--seed", seed, minimum=0)
    check.nonnegative("--goal", goal, "target units²")
    if max_fail is not None and not max_fail > 0:
        raise ConfigError("--max-fail", max_fail, "a number > 0 (inf disables validation stops)")
    X, Y = read_columns(data, input_names, target_names)
    from agvtrack.report.run_folders import training_split_summary, write_training_run

    net = MLP([len(input_names), *sizes, len(target_names)], transfer_names, seed=seed)
    try:
        net.configure(X, Y)
    except ValueError as exc:
        raise ConfigError(
            "--data", str(data), f"columns the network can learn from ({exc})"
        ) from None

    with RunFolder(out, force=force, command="train") as folder:
        with progress_bar(*TRAINING_FIELDS, console=console) as bar:
            task = bar.add_task("training", total=epochs, **dict.fromkeys(TRAINING_FIELDS, "-"))
            trained, record = train(
                net,
                X,
                Y,
                algorithm,
                stop=Stop(epochs=epochs, goal=goal, max_fail=max_fail),
                options=LMOptions(damping=damping, geodesic=geodesic)
                if algorithm in ("lm", "br")
                else None,
                division=Division(seed=seed),
                progress=training_callback(bar, task),
            )
            bar.update(task, completed=record.num_epochs)
        splits = training_split_summary(trained, record, X, Y)
        summary = {
            "data": str(data),
            "inputs": input_names,
            "targets": target_names,
            "layer_sizes": list(trained.layer_sizes),
            "transfer": trained.transfer,
            "algorithm": algorithm,
            "damping": damping,
            "geodesic": geodesic,
            "seed": seed,
            "epochs": record.num_epochs,
            "best_epoch": record.best_epoch,
            "stop": record.stop,
            "stop_message": record.stop_message,
            "stop_detail": record.stop_detail,
            "performance_units": record.performance_units,
            "splits": splits,
        }
        write_training_run(folder, trained, record, X, Y, summary)

    arch = "-".join(str(s) for s in trained.layer_sizes)
    stdout.print(
        f"[bold]{algorithm}[/] {arch} ({', '.join(trained.transfer)}): "
        f"{record.num_epochs} epochs, best epoch {record.best_epoch}. {record.stop_message}"
    )
    for name, stats in splits.items():
        stdout.print(
            f"  {name:<10} {stats['samples']:>6} samples  MSE {stats['mse']:.4e}  "
            f"R {stats['R']:.6f}"
        )
    stdout.print(f"  → {out}/")
