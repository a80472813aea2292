"""The text `kiss-imu inspect` prints after the topic table: what the sample says, and the entry."""

from __future__ import annotations

from pathlib import Path

from kiss_imu.errors import InputError
from kiss_imu.onboard.entry import Choices, build_entry, fmt_pose
from kiss_imu.onboard.params_edit import render_entry
from kiss_imu.onboard.survey import BagSurvey, CloudSurvey, ImuSurvey


def format_survey(s: BagSurvey) -> list[str]:
    lines = []
    for c in s.clouds.values():
        lines += _cloud(c)
    for i in s.imus.values():
        lines += _imu(i)
    lines.append("\n/tf_static:" + ("" if s.tf_edges else " none"))
    for parent, child, T in s.tf_edges[:20]:
        lines.append(f"    {parent} -> {child}: x y z qx qy qz qw = {fmt_pose(T)}")
    for lt, c in s.clouds.items():
        for it, i in s.imus.items():
            T = s.T_imu_lidar(lt, it)
            what = f"= {fmt_pose(T)}" if T is not None else "no path (give --extrinsic to kiss-imu add)"
            lines.append(f"    T_imu_lidar ({i.frame or '?'} -> {c.frame or '?'}) {what}")
    return lines


def _cloud(c: CloudSurvey) -> list[str]:
    pts = sorted(c.points)
    out = [f"\nsample of {c.topic}: first {c.sampled} of {c.count} sweeps, frame {c.frame!r}",
           f"    points per sweep: {pts[0]}..{pts[-1]} (median {pts[len(pts) // 2]}), "
           + (f"organised {c.height} x {c.width}" if c.organised else "unorganised (height 1)")]
    n = max(c.n_points, 1)
    out.append(f"    returns dropped by extraction: zero (0,0,0) {100 * c.n_zero / n:.2f} %, "
               f"non-finite {100 * c.n_nonfinite / n:.2f} % (of {c.n_points} points)")
    if c.period_s:
        out.append(f"    sweep period (header stamps): {c.period_s:.6f} s ({1 / c.period_s:.2f} Hz)")
    if c.time_field is None:
        out.append("    per-point time: none of time/t/timestamp; every point would be at the header stamp")
    else:
        out.append(f"    per-point time {c.time_field!r} ({c.time_unit}, {c.time_reference}): span {c.span_s:.6f} s "
                   f"per sweep (median)")
        out.append(f"    stamp: {c.stamp}: {c.stamp_note}")
    return out


def _imu(i: ImuSurvey) -> list[str]:
    out = [f"\nsample of {i.topic}: first {i.sampled} of {i.count} messages, frame {i.frame!r}"]
    if i.sampled < 2:
        return out + ["    too few messages to say more"]
    out.append(f"    rate (header stamps): {i.rate_hz:.2f} Hz, jitter {i.jitter_pct:.2f} % (std/median period), "
               f"largest deviation {i.max_dev_ms:.3f} ms")
    out.append(f"    gaps (> 2 periods): {i.gaps}" + (f", longest {i.longest_gap_s:.4f} s" if i.gaps else "")
               + (f"; {i.not_increasing} repeated or backward stamps" if i.not_increasing else ""))
    at_rest = f"{i.static_samples} samples at rest" if i.static_samples >= 10 else \
        f"only {i.static_samples} samples at rest: median over all"
    unit = {"m/s^2": "m/s^2", "g": "g (extraction converts with accel_unit: g)"}.get(i.accel_unit or "",
                                                                                   "neither g nor m/s^2")
    out.append(f"    |a| at rest: {i.accel_norm:.4f} ({at_rest}) -> unit {unit}")
    out.append(f"    largest |w|: {i.gyro_max:.4f}" + (" (above 2000 deg/s in rad/s: deg/s?)" if i.gyro_max > 34.9
                                                      else ""))
    return out


def format_entry(s: BagSurvey, choices: Choices, project: Path) -> list[str]:
    """The entry `kiss-imu add` would write, or why it cannot be inferred."""
    try:
        e = build_entry(s, choices, project)
    except InputError as exc:
        return [f"\nkiss-imu add cannot infer the entry: {exc}"]
    head = ("\nthe entry `kiss-imu add " + str(s.path) + " --dataset NAME --role train|test` would write "
            "(under sequences:, with your dataset and role):")
    return [head, render_entry(e.key, e.data, e.notes).rstrip()]
