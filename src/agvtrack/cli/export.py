"""``agvtrack export``: write a saved network as ONNX, C99 or a MATLAB ``.mat`` file."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer

from agvtrack.cli.app import app, friendly_errors
from agvtrack.cli.options import option
from agvtrack.errors import ConfigError

__all__ = ["EXPORT_FORMATS", "export_command"]

EXPORT_FORMATS: tuple[str, ...] = ("onnx", "c", "mat")


@app.command("export")
@friendly_errors
def export_command(
    network: Annotated[Path, typer.Argument(help="Network JSON written by MLP.save / train.")],
    format: Annotated[str, typer.Option("--format", help="onnx, c or mat.")],
    out: Annotated[Path, option("Output file (onnx, mat) or folder for NAME.c/NAME.h (c).")],
    name: Annotated[
        str | None, option("C name (c only); default: the network file's stem.")
    ] = None,
    force: Annotated[bool, option("Replace existing files that are not earlier exports.")] = False,
) -> None:
    """Export a trained network (processing included) to ONNX, C99 or MATLAB."""
    if format not in EXPORT_FORMATS:
        raise ConfigError("--format", format, f"one of {', '.join(EXPORT_FORMATS)}")
    if name is not None and format != "c":
        raise ConfigError("--name", name, "only with --format c")
    if not network.is_file():
        raise ConfigError("NETWORK", str(network), "an existing network JSON file (MLP.save)")
    from agvtrack import export
    from agvtrack.nn import MLP
    from agvtrack.progress import stage

    net = MLP.load(network)
    shape = f"{'-'.join(map(str, net.layer_sizes))} {'/'.join(net.transfer)}"
    try:
        with stage(f"exporting {network} to {format}"):
            if format == "onnx":
                written = [export.to_onnx(net, out, force=force)]
            elif format == "mat":
                written = [export.to_mat(net, out, force=force)]
            else:
                if name is None:
                    name = re.sub(r"\W", "_", network.stem)
                    if not re.match(r"[A-Za-z_]", name):
                        name = f"net_{name}"
                written = list(export.to_c(net, out, name, force=force))
    except ConfigError as exc:
        option = {"path": "--out", "folder": "--out", "name": "--name"}.get(exc.field)
        if option is None:
            raise
        raise ConfigError(option, exc.value, exc.allowed) from None
    typer.echo(f"wrote {', '.join(map(str, written))} ({format}, network {shape})")
