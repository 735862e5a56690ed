"""``agvtrack export``: write a saved network or controller as ONNX, C99 or a MATLAB file.

The input is a network JSON (``MLP.save``, ``agvtrack train``), the tracker's weights JSON
(``nn_tracker_weights``, ``agvtrack train-tracker``), the preview tracker's parameters
(``preview_tracker_weights``, ``nn_preview.json`` of ``agvtrack train-preview``), tuned
gains (``gains.json`` of ``agvtrack tune``) or a TOML file whose ``[controller]`` table (with
``[vehicle]`` for the model) names any registered controller.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Annotated, Any

import typer

from agvtrack.cli.app import app, friendly_errors
from agvtrack.cli.options import option
from agvtrack.errors import ConfigError

__all__ = ["EXPORT_FORMATS", "PRECISIONS", "export_command"]

EXPORT_FORMATS: tuple[str, ...] = ("onnx", "c", "mat", "fmu")
PRECISIONS: tuple[str, ...] = ("float64", "float32")


def _json_kind(path: Path) -> str | None:
    """The ``kind`` of a JSON file, ``None`` if it has none or does not parse (the loader of
    the file then says what is wrong)."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(1 << 20)
        document = json.loads(head.decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    return document.get("kind") if isinstance(document, dict) else None


def _load(source: Path) -> tuple[Any, str]:
    """The network or controller in ``source`` and a short description of it."""
    if source.suffix.lower() == ".toml":
        from agvtrack.config import load_config
        from agvtrack.control import make_controller

        config = load_config(source)
        controller = make_controller(dict(config.controller), config.vehicle_params())
        controller.reset(1)  # builds what the law needs (the LQR's gain tables)
        return controller, f"controller {config.controller['name']}"
    kind = _json_kind(source)
    if kind == "tuned_gains":
        from agvtrack.control import make_controller
        from agvtrack.io import read_json
        from agvtrack.vehicle import VehicleParams

        record = read_json(source, kind="tuned_gains", field="NETWORK")
        try:
            table: dict[str, Any] = {
                "name": record["controller_kind"],
                "topology": record["topology"],
                **{loop: dict(record["gains"][loop]) for loop in ("heading", "speed")},
            }
            settings = dict(record.get("settings") or {})
        except (KeyError, TypeError, ValueError):
            raise ConfigError(
                "NETWORK", str(source), "a tuned gains file written by agvtrack tune"
            ) from None
        if table["name"] == "fopid" and settings.get("realization"):
            table["realization"] = settings["realization"]
        if "sample_time" in settings:
            table["sample_time"] = settings["sample_time"]
        controller = make_controller(table, VehicleParams())
        controller.reset(1)
        return controller, f"controller {table['name']} ({table['topology']}, tuned)"
    if kind == "nn_tracker_weights":
        from agvtrack.control.nn_tracker import NNTrackerController

        controller = NNTrackerController.from_file(source)
        controller.reset(1)
        return controller, f"controller nn_tracker {'-'.join(map(str, controller.net.sizes))}"
    if kind == "preview_tracker_weights":
        from agvtrack.control.preview_tracker import PreviewTrackerController

        controller = PreviewTrackerController.from_file(source)
        controller.reset(1)
        return controller, f"controller nn_preview {'-'.join(map(str, controller.net.sizes))}"
    from agvtrack.nn import MLP

    net = MLP.load(source, field="NETWORK")
    return net, f"network {'-'.join(map(str, net.layer_sizes))} {'/'.join(net.transfer)}"


@app.command("export")
@friendly_errors
def export_command(
    network: Annotated[
        Path,
        typer.Argument(
            help="Network JSON (MLP.save / train), tracker weights JSON (train-tracker), "
            "tuned gains JSON (tune) or a TOML file with a \\[controller] table."
        ),
    ],
    format: Annotated[
        str,
        typer.Option("--format", help="onnx, c, mat (networks only) or fmu (controllers only)."),
    ],
    out: Annotated[
        Path, option("Output file (onnx, mat, fmu: NAME.fmu) or folder for NAME.c/NAME.h (c).")
    ],
    name: Annotated[str | None, option("C name (c only); default: the input file's stem.")] = None,
    precision: Annotated[
        str, option("Arithmetic of the artefact (c, onnx): float64 or float32.")
    ] = "float64",
    gl_samples: Annotated[
        int | None,
        option("History \\[samples] of full-memory Grünwald–Letnikov operators (c only)."),
    ] = None,
    force: Annotated[bool, option("Replace existing files that are not earlier exports.")] = False,
) -> None:
    """Export a trained network or a controller (its whole law) to ONNX, C99, MATLAB or an
    FMI 2.0 co-simulation FMU."""
    if format not in EXPORT_FORMATS:
        raise ConfigError("--format", format, f"one of {', '.join(EXPORT_FORMATS)}")
    if name is not None and format != "c":
        raise ConfigError("--name", name, "only with --format c")
    if precision not in PRECISIONS:
        raise ConfigError("--precision", precision, f"one of {', '.join(PRECISIONS)}")
    if precision != "float64" and format == "mat":
        raise ConfigError("--precision", precision, "float64 with --format mat")
    if gl_samples is not None and format not in ("c", "fmu"):
        raise ConfigError("--gl-samples", gl_samples, "only with --format c or fmu")
    if not network.is_file():
        raise ConfigError(
            "NETWORK",
            str(network),
            "an existing network, tracker weights or tuned gains JSON, or a TOML file with "
            "[controller]",
        )
    from agvtrack import export
    from agvtrack.nn import MLP
    from agvtrack.progress import stage

    obj, shape = _load(network)
    if format == "mat" and not isinstance(obj, MLP):
        raise ConfigError(
            "--format", format, "onnx, c or fmu for a controller (mat: networks only)"
        )
    if format == "fmu" and isinstance(obj, MLP):
        raise ConfigError(
            "--format", format, "onnx, c or mat for a network (fmu: controllers only)"
        )
    try:
        with stage(f"exporting {network} to {format}"):
            if format == "onnx":
                written = [export.to_onnx(obj, out, precision=precision, force=force)]
            elif format == "mat":
                written = [export.to_mat(obj, out, force=force)]
            elif format == "fmu":
                written = [
                    export.to_fmu(obj, out, precision=precision, gl_samples=gl_samples, force=force)
                ]
            else:
                if name is None:
                    name = re.sub(r"\W", "_", network.stem)
                    if not re.match(r"[A-Za-z_]", name):
                        name = f"net_{name}"
                written = list(
                    export.to_c(
                        obj, out, name, precision=precision, gl_samples=gl_samples, force=force
                    )
                )
    except ConfigError as exc:
        option_name = {
            "path": "--out",
            "folder": "--out",
            "name": "--name",
            "gl_samples": "--gl-samples",
            "precision": "--precision",
            "platform": "--format",
        }.get(exc.field)
        if format == "fmu" and exc.field == "name":
            option_name = "--out"  # the FMU's model identifier is the file's stem
        if option_name is None:
            raise
        raise ConfigError(option_name, exc.value, exc.allowed) from None
    suffix = "" if precision == "float64" else f", {precision}"
    typer.echo(f"wrote {', '.join(map(str, written))} ({format}{suffix}, {shape})")
