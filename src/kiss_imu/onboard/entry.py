"""The `sequences.<key>` entry a surveyed bag needs, or a refusal naming the flag to give.

Everything that can be read from the bag is (topics, per-point time layout and stamp, units,
/tf_static); what cannot (which of two clouds, an extrinsic absent from /tf_static, an |a| that
is neither g nor m/s^2) is refused with the `kiss-imu add` flag that settles it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from kiss_imu.config.sequence import GroundTruth, SequenceParams
from kiss_imu.errors import InputError, KissImuError
from kiss_imu.io.groundtruth import read_groundtruth_file
from kiss_imu.io.pointcloud2 import UNIT_NS
from kiss_imu.onboard.survey import MAX_SWEEP_S, BagSurvey, CloudSurvey

DEFAULT_MIN_POINTS = 100


@dataclass
class Choices:
    """What the user said on the command line (None: infer from the bag)."""
    dataset: str = "<dataset>"
    role: str = "<train|test>"
    key: str | None = None
    lidar_topic: str | None = None
    imu_topic: str | None = None
    extrinsic: list[float] | None = None      # x y z qx qy qz qw
    extrinsic_from_tf: bool = False
    gt: str | None = None                     # file (or topic for --gt-format topic)
    gt_format: str = "tum"
    gt_frame: str = "imu"
    gt_times: str | None = None               # KITTI times file
    accel_unit: str | None = None
    gyro_unit: str | None = None
    time_unit: str | None = None


@dataclass
class Entry:
    key: str
    data: dict                                # the YAML mapping of sequences.<key>
    notes: dict[str, str]                     # dotted field -> why it has this value (YAML comments)


def default_key(bag: Path) -> str:
    """The bag's name without suffix, reduced to the characters sequence keys allow."""
    name = bag.resolve().name
    for suffix in (".bag", ".mcap", ".db3"):
        name = name.removesuffix(suffix)
    return "".join(c if (c.isascii() and (c.isalnum() or c in "_-")) else "_" for c in name) or "recording"


def pick_topic(found: list[str], given: str | None, kind: str, flag: str, survey: BagSurvey) -> str:
    where = f"recording {survey.path}"
    if given is not None:
        if given not in found:
            raise InputError(f"{where}: {flag} {given!r} is not a {kind} topic of the bag; its {kind} "
                             f"topics: {found or 'none'}")
        return given
    if not found:
        raise InputError(f"{where}: no {kind} topic in the bag (kiss-imu inspect lists its topics)")
    if len(found) > 1:
        raise InputError(f"{where}: {len(found)} {kind} topics {found}; say which with {flag} TOPIC")
    return found[0]


def build_entry(survey: BagSurvey, c: Choices, project: Path) -> Entry:
    """The entry for `survey`'s bag, paths relative to `project` (the directory of params.yaml)."""
    lidar = pick_topic(sorted(survey.clouds), c.lidar_topic, "sensor_msgs/PointCloud2", "--lidar-topic", survey)
    imu = pick_topic(sorted(survey.imus), c.imu_topic, "sensor_msgs/Imu", "--imu-topic", survey)
    cl, im = survey.clouds[lidar], survey.imus[imu]
    notes: dict[str, str] = {}
    where = f"recording {survey.path}"
    if cl.sampled == 0:
        raise InputError(f"{where}: topic {lidar} has no messages to read")
    if im.sampled < 2:
        raise InputError(f"{where}: topic {imu} has {im.sampled} messages; expected at least 2")

    root, bag = _root_and_bag(survey.path, project)
    entry: dict = {"dataset": c.dataset, "role": c.role, "root": root, "bag": bag}
    entry["lidar"] = _lidar(cl, c, notes, where)
    entry["imu"] = _imu(im, c, notes, where)
    entry["extrinsic"] = _extrinsic(survey, lidar, imu, c, notes, where)
    if c.gt is not None:
        entry["ground_truth"] = _ground_truth(c, project / root, notes)
    key = c.key or default_key(survey.path)
    try:
        SequenceParams.model_validate({**entry, "dataset": "d", "role": "train"})
    except Exception as exc:  # a bug here, not a user error: say what was built
        raise InputError(f"{where}: the entry built for sequences.{key} does not validate: {exc}") from None
    return Entry(key, entry, notes)


def _root_and_bag(path: Path, project: Path) -> tuple[str, str]:
    """root = the directory holding the recording (extract@<key> depends on all of it), bag = its name."""
    rec = path.resolve()
    parent = rec.parent
    try:
        root = parent.relative_to(project.resolve()).as_posix() or "."
    except ValueError:
        root = str(parent)
    return root, rec.name


def _lidar(cl: CloudSurvey, c: Choices, notes: dict, where: str) -> dict:
    out: dict = {"topic": cl.topic}
    if cl.time_field is None:
        if c.time_unit is not None:
            raise InputError(f"{where}: topic {cl.topic} has no per-point time field among {cl.fields}; "
                             "--time-unit needs one (write lidar.time_field by hand)")
        out["time_field"] = "none"
        notes["lidar.time_field"] = (f"no time/t/timestamp field among {cl.fields}: every point at the "
                                     "header stamp, no deskewing; name the field by hand if it has another name")
    else:
        unit = c.time_unit or cl.time_unit
        span = cl.span_s * UNIT_NS[unit] / UNIT_NS[cl.time_unit]  # the span if read in `unit`
        if c.time_unit is None and not 0.0 < span <= MAX_SWEEP_S:
            raise InputError(f"{where}: topic {cl.topic}: per-point time {cl.time_field!r} read as {unit} spans "
                             f"{span:.6g} s per sweep (expected 0 < span <= {MAX_SWEEP_S} s); give its unit "
                             "with --time-unit s|ms|us|ns")
        out.update(time_field=cl.time_field, time_unit=unit, time_reference=cl.time_reference, stamp=cl.stamp)
        notes["lidar.stamp"] = f"point time - stamp {cl.offset_min_s:+.4f}..{cl.offset_max_s:+.4f} s"
    kept = cl.kept_min
    out["min_points"] = DEFAULT_MIN_POINTS if kept >= 2 * DEFAULT_MIN_POINTS else max(1, kept // 2)
    if out["min_points"] != DEFAULT_MIN_POINTS:
        notes["lidar.min_points"] = f"half the fewest points a sampled sweep keeps ({kept})"
    out["drop_zero_points"] = True
    return out


def _imu(im, c: Choices, notes: dict, where: str) -> dict:
    accel = c.accel_unit or im.accel_unit
    if accel is None:
        raise InputError(f"{where}: topic {im.topic}: median |a| at rest is {im.accel_norm:.4g}, neither "
                         "~9.81 (m/s^2) nor ~1 (g); give the unit with --accel-unit m/s^2|g")
    if c.accel_unit is None:
        notes["imu.accel_unit"] = f"|a| at rest {im.accel_norm:.4f}"
    gyro = c.gyro_unit or "rad/s"
    # Period x 5: a few lost samples are worth a line in extract.json, jitter is not.
    gap = round(max(5.0 / im.rate_hz, 0.002), 4) if im.rate_hz > 0 else 0.05
    return {"topic": im.topic, "gyro_unit": gyro, "accel_unit": accel, "gap_warn_s": gap}


def _extrinsic(survey: BagSurvey, lidar: str, imu: str, c: Choices, notes: dict, where: str) -> dict:
    cl, im = survey.clouds[lidar], survey.imus[imu]
    if c.extrinsic is not None and c.extrinsic_from_tf:
        raise InputError("give either --extrinsic x y z qx qy qz qw or --extrinsic-from-tf, not both")
    if c.extrinsic is not None:
        if len(c.extrinsic) != 7:
            raise InputError(f"--extrinsic {c.extrinsic}: expected 7 numbers x y z qx qy qz qw "
                             "(pose of the LiDAR in the IMU frame)")
        q = np.asarray(c.extrinsic[3:], dtype=np.float64)
        if abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise InputError(f"--extrinsic {c.extrinsic}: quaternion norm {np.linalg.norm(q):.6f}, expected 1")
        notes["extrinsic.T_imu_lidar"] = "from --extrinsic"
        return {"T_imu_lidar": [float(v) for v in c.extrinsic], "from_tf_static": False}
    T = survey.T_imu_lidar(lidar, imu)
    if T is None:
        frames = sorted({f for p, ch, _ in survey.tf_edges for f in (p, ch)})
        have = f"/tf_static frames {frames}" if frames else "no /tf_static"
        raise InputError(f"{where}: no LiDAR-IMU extrinsic: {have}, no path from IMU frame {im.frame!r} to "
                         f"LiDAR frame {cl.frame!r}; give --extrinsic x y z qx qy qz qw (pose of the LiDAR in "
                         "the IMU frame; 0 0 0 0 0 0 1 if they coincide)")
    notes["extrinsic.from_tf_static"] = f"{im.frame} -> {cl.frame}: {fmt_pose(T)}"
    return {"from_tf_static": True}


def _ground_truth(c: Choices, root: Path, notes: dict) -> dict:
    if c.gt_format == "topic":
        gt = {"format": "topic", "topic": c.gt, "frame": c.gt_frame}
    else:
        path = Path(c.gt).resolve()
        if not path.is_file():
            raise InputError(f"--gt {c.gt}: no such file")
        rel = os.path.relpath(path, root.resolve())
        if rel.startswith(".."):
            raise InputError(f"--gt {c.gt}: expected a file in the recording's directory {root} (root, which "
                             "extraction reads it from and DVC tracks); move it there")
        gt = {"format": c.gt_format, "path": Path(rel).as_posix(), "frame": c.gt_frame}
        if c.gt_format == "kitti":
            if c.gt_times is None:
                raise InputError("--gt-format kitti: give the times file with --gt-times FILE")
            gt["times_path"] = Path(os.path.relpath(Path(c.gt_times).resolve(), root.resolve())).as_posix()
    try:
        parsed = GroundTruth.model_validate(gt)
        if c.gt_format != "topic":
            n = len(read_groundtruth_file(parsed, root)[0])
            notes["ground_truth.path"] = f"{n} poses read"
    except KissImuError as exc:
        raise InputError(f"--gt {c.gt} (--gt-format {c.gt_format}): {exc}") from None
    except ValueError as exc:
        raise InputError(f"--gt {c.gt} (--gt-format {c.gt_format}): {exc}") from None
    return gt


def fmt_pose(T: np.ndarray) -> str:
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return " ".join(f"{v:.9g}" for v in [*T[:3, 3], *q])
