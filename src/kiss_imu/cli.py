"""The `kiss-imu` command: what a user runs by hand (DVC runs the stages)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from kiss_imu.errors import KissImuError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="KISS-IMU: self-supervised inertial odometry as a DVC pipeline.")


def _fail(exc: KissImuError) -> None:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2)


@app.command("params")
def params_cmd(
    overrides: Annotated[Optional[list[str]], typer.Argument(
        help="Hydra overrides: presets (dataset=tiny) and values (train.epochs=3)")] = None,
    output: Annotated[Path, typer.Option("--output", "-o", help="file to write")] = Path("params.yaml"),
    conf: Annotated[Path, typer.Option(help="config directory")] = Path("conf"),
    show: Annotated[bool, typer.Option("--print", help="print instead of writing")] = False,
) -> None:
    """Compose presets from conf/ into params.yaml (validated before writing)."""
    from kiss_imu.config.compose import compose_params, dump_params, write_params
    from kiss_imu.config.params import validate_params
    overrides = overrides or []
    try:
        if show:
            data = compose_params(conf, overrides)
            validate_params(data, source="composition")
            typer.echo(dump_params(data, overrides), nl=False)
        else:
            write_params(conf, overrides, output)
            typer.echo(f"wrote {output} from {conf} {' '.join(overrides)}")
    except KissImuError as exc:
        _fail(exc)


@app.command("presets")
def presets_cmd(conf: Annotated[Path, typer.Option(help="config directory")] = Path("conf")) -> None:
    """List the config groups in conf/ and their presets."""
    from kiss_imu.config.compose import list_presets
    for group, options in list_presets(conf).items():
        typer.echo(f"{group}: {', '.join(options)}")


@app.command("validate")
def validate_cmd(path: Annotated[Path, typer.Argument(help="params file")] = Path("params.yaml")) -> None:
    """Validate a params file; print every bad key with its value and what was expected."""
    from kiss_imu.config import load_params
    try:
        p = load_params(path)
    except KissImuError as exc:
        _fail(exc)
    typer.echo(f"{path}: ok ({len(p.sequences)} sequences in {len(p.datasets)} datasets)")


@app.command("inspect")
def inspect_cmd(bag: Annotated[Path, typer.Argument(help="a ROS1 .bag, or a ROS2 bag directory / .mcap / .db3")]) -> None:
    """Print a bag's topics, types, counts, rates and each PointCloud2 topic's fields."""
    from kiss_imu.io.inspect import inspect_bag
    try:
        typer.echo(inspect_bag(bag))
    except KissImuError as exc:
        _fail(exc)


@app.command("repro")
def repro_cmd(
    targets: Annotated[Optional[list[str]], typer.Argument(help="stages or dvc.yaml files (default: all)")] = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", min=1, help="stages run at once as local processes")] = 1,
    ray: Annotated[Optional[str], typer.Option(
        "--ray", metavar="ADDRESS",
        help="run each stage as a task on the Ray cluster at ADDRESS ('auto': the one `ray start` began here)")] = None,
) -> None:
    """Run the stale stages concurrently (DVC plans and records them, as `dvc repro` would)."""
    from kiss_imu.repro import State, repro
    try:
        resources = None
        if ray is not None:
            from kiss_imu.config import load_params
            scaling = load_params("params.yaml").scaling
            resources = lambda stage: (scaling.for_stage(stage).cpus, scaling.for_stage(stage).memory_gb)  # noqa: E731
        outcomes = repro(targets or [], jobs=jobs, use_ray=ray is not None, ray_address=ray, resources=resources)
    except KissImuError as exc:
        _fail(exc)
    failed = [n for n, o in outcomes.items() if o.state in (State.FAILED, State.BLOCKED)]
    if failed:
        typer.echo(f"error: {len(failed)} stage(s) failed or not run: {', '.join(failed)}", err=True)
        raise typer.Exit(1)


def main() -> None:  # pragma: no cover - console entry
    sys.exit(app())


if __name__ == "__main__":  # pragma: no cover
    app()
