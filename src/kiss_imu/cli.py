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
def inspect_cmd(
    bag: Annotated[Path, typer.Argument(help="a ROS1 .bag, or a ROS2 bag directory / .mcap / .db3")],
    lidar_topic: Annotated[Optional[str], typer.Option(help="PointCloud2 topic for the entry")] = None,
    imu_topic: Annotated[Optional[str], typer.Option(help="Imu topic for the entry")] = None,
    params: Annotated[Path, typer.Option(help="params file (its directory roots the paths)")] = Path("params.yaml"),
) -> None:
    """Print a bag's topics, fields, what a sample of sweeps and IMU messages implies, and its entry."""
    from kiss_imu.io.inspect import inspect_bag
    from kiss_imu.onboard.entry import Choices
    from kiss_imu.onboard.report import format_entry, format_survey
    from kiss_imu.onboard.survey import survey_bag
    try:
        s = survey_bag(bag)
        text = [inspect_bag(bag), *format_survey(s),
                *format_entry(s, Choices(lidar_topic=lidar_topic, imu_topic=imu_topic), params.resolve().parent)]
        typer.echo("\n".join(text))
    except KissImuError as exc:
        _fail(exc)


@app.command("add")
def add_cmd(
    bag: Annotated[Path, typer.Argument(help="a ROS1 .bag, or a ROS2 bag directory")],
    dataset: Annotated[str, typer.Option(help="dataset the sequence belongs to (new or existing)")],
    role: Annotated[str, typer.Option(help="train (seen) or test (unseen)")],
    key: Annotated[Optional[str], typer.Option(help="sequence key (default: the bag's name)")] = None,
    lidar_topic: Annotated[Optional[str], typer.Option(help="PointCloud2 topic, if the bag has several")] = None,
    imu_topic: Annotated[Optional[str], typer.Option(help="Imu topic, if the bag has several")] = None,
    extrinsic: Annotated[Optional[tuple[float, float, float, float, float, float, float]], typer.Option(
        help="pose of the LiDAR in the IMU frame: x y z qx qy qz qw")] = None,
    extrinsic_from_tf: Annotated[bool, typer.Option(help="take T_imu_lidar from /tf_static")] = False,
    gt: Annotated[Optional[str], typer.Option(help="ground-truth file in the recording's directory (or topic)")] = None,
    gt_format: Annotated[str, typer.Option(help="tum | kitti | csv | topic")] = "tum",
    gt_frame: Annotated[str, typer.Option(help="whose pose the ground truth gives: imu | lidar")] = "imu",
    gt_times: Annotated[Optional[str], typer.Option(help="KITTI: times file")] = None,
    accel_unit: Annotated[Optional[str], typer.Option(help="m/s^2 | g (default: from |a| at rest)")] = None,
    gyro_unit: Annotated[Optional[str], typer.Option(help="rad/s | deg/s (default rad/s)")] = None,
    time_unit: Annotated[Optional[str], typer.Option(help="unit of the per-point time: s | ms | us | ns")] = None,
    platform: Annotated[str, typer.Option(help="new dataset: wheeled | legged | handheld")] = "wheeled",
    imu_noise_like: Annotated[Optional[str], typer.Option(
        help="new dataset: copy imu_noise from this dataset of params.yaml or conf/dataset preset")] = None,
    imu_noise: Annotated[Optional[tuple[float, float, float, float, float, float]], typer.Option(
        help="new dataset: gyro_noise_density gyro_random_walk accel_noise_density accel_random_walk "
             "gyro_bias_sigma accel_bias_sigma")] = None,
    params: Annotated[Path, typer.Option(help="params file to append to")] = Path("params.yaml"),
    conf: Annotated[Path, typer.Option(help="config directory (presets for --imu-noise-like)")] = Path("conf"),
) -> None:
    """Append a validated sequences.<key> entry for BAG (and its dataset, if new) to params.yaml."""
    from kiss_imu.onboard.add import add_recording
    from kiss_imu.onboard.entry import Choices
    choices = Choices(dataset=dataset, role=role, key=key, lidar_topic=lidar_topic, imu_topic=imu_topic,
                      extrinsic=list(extrinsic) if extrinsic else None, extrinsic_from_tf=extrinsic_from_tf,
                      gt=gt, gt_format=gt_format, gt_frame=gt_frame, gt_times=gt_times, accel_unit=accel_unit,
                      gyro_unit=gyro_unit, time_unit=time_unit)
    try:
        typer.echo(add_recording(bag, choices, params, conf, platform, imu_noise_like,
                                 list(imu_noise) if imu_noise else None))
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
