"""LiDAR outage spans: the placement rule of evaluate.auto_outages, explicit spans overriding it,
the too-short shrink and error, and the in-outage APE against a direct numpy computation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kiss_imu.config.evaluate import EvaluateParams
from kiss_imu.config.sequence import OutageSpan
from kiss_imu.errors import ParamsError
from kiss_imu.eval.metrics import Trajectory, ape_errors
from kiss_imu.eval.outages import OutagePlan, auto_spans, in_outage_ape, plan_outages, spans_ns

S = 1_000_000_000
T0 = 7 * S


def test_auto_spans_centred_in_equal_slots_after_the_gravity_window():
    # window [0.5 + 1.0, 40.5] s after t0: 39 s, two slots of 19.5 s, 5 s spans centred in each
    spans = auto_spans("seq", T0, T0 + S // 2, T0 + 40 * S + S // 2, 1.0, 2, 5.0)
    assert spans == [(8.75, 5.0), (28.25, 5.0)]
    assert auto_spans("seq", T0, T0, T0 + 10 * S, 1.0, 0, 5.0) == []


@pytest.mark.parametrize("seed", range(20))
def test_auto_spans_inside_non_overlapping_deterministic(seed):
    rng = np.random.default_rng(seed)
    lo = T0 + int(rng.integers(0, 2 * S))
    init = float(rng.uniform(0.0, 3.0))
    n = int(rng.integers(1, 6))
    d = float(rng.uniform(0.1, 8.0))
    hi = lo + round((init + n * d) * S) + int(rng.integers(1, 30 * S))
    spans = auto_spans("seq", T0, lo, hi, init, n, d)
    assert spans == auto_spans("seq", T0, lo, hi, init, n, d)
    assert len(spans) == n
    ns = spans_ns(spans, T0)
    assert ns[0, 0] >= lo + round(init * S) and ns[-1, 1] <= hi
    assert (ns[1:, 0] > ns[:-1, 1]).all()  # a gap between consecutive spans
    assert np.all(ns[:, 1] - ns[:, 0] == round(d * S))


def test_too_short_sequence_shrinks_the_spans_to_half_a_slot_and_says_so():
    # 10 s window after the gravity window: slots of 4.5 s cannot hold 5 s; spans of 2.25 s centred in them
    spans = auto_spans("wheeled_open", T0, T0, T0 + 10 * S, 1.0, 2, 5.0)
    assert spans == [(2.125, 2.25), (6.625, 2.25)]
    plan = plan_outages(EvaluateParams(), "wheeled_open", "test", None, T0, T0, T0 + 10 * S, 1.0)
    assert plan.shrunk and plan.spans_s == spans
    # exactly n * d: the spans would touch, so they shrink too
    assert auto_spans("s", T0, T0, T0 + 11 * S, 1.0, 2, 5.0) == [(2.25, 2.5), (7.25, 2.5)]
    assert not plan_outages(EvaluateParams(), "s", "test", None, T0, T0, T0 + 12 * S, 1.0).shrunk


def test_sequence_without_time_after_the_gravity_window_names_itself_its_duration_and_the_need():
    with pytest.raises(ParamsError) as exc:
        auto_spans("own_bag", T0, T0 + S // 10, T0 + S, 1.0, 2, 5.0)
    msg = str(exc.value)
    assert msg.startswith("evaluate.auto_outages: sequence own_bag has 0.900 s of IMU and ICP edges, "
                          "0.000 s after pgo.init_duration = 1 s; 2 spans of 5 s need more than 10 s there")
    assert "sequences.own_bag.outages explicitly ([] for none)" in msg


def test_plan_explicit_spans_override_the_rule_and_only_test_sequences_get_it():
    e = EvaluateParams()
    a = [OutageSpan(start_s=3.0, duration_s=1.5)]  # sequences.a.outages; b has [], c none
    args = (T0, T0, T0 + 40 * S, 1.0)
    assert plan_outages(e, "a", "test", a, *args) == OutagePlan([(3.0, 1.5)], "explicit")
    assert plan_outages(e, "b", "test", [], *args) == OutagePlan([], "explicit")
    assert plan_outages(e, "a", "train", a, *args) == OutagePlan([(3.0, 1.5)], "explicit")
    assert plan_outages(e, "c", "train", None, *args) == OutagePlan([], "none")
    # ICP edges that begin 2.5 s after the IMU move the gravity window, and the earliest span, with them
    late = (T0, T0 + 5 * S // 2, T0 + 40 * S, 1.0)
    assert plan_outages(e, "a", "test", [OutageSpan(start_s=3.5, duration_s=1.0)], *late).spans_s == [(3.5, 1.0)]
    with pytest.raises(ParamsError) as exc:
        plan_outages(e, "a", "test", a, *late)
    assert str(exc.value) == ("sequences.a.outages: span start_s = 3.0 s; expected >= 3.500 s: the ICP edges start "
                              "2.500 s after the first IMU sample, and the gravity window needs their first "
                              "pgo.init_duration = 1 s")
    plan = plan_outages(e, "c", "test", None, *args)
    assert plan == OutagePlan(auto_spans("c", *args, 2, 5.0), "auto") and len(plan.spans_s) == 2
    off = EvaluateParams(auto_outages={"spans": 0})
    assert plan_outages(off, "c", "test", None, *args) == OutagePlan([], "none")
    # a sequence with no time for the rule only fails where the rule applies
    short = (T0, T0, T0 + S // 2, 1.0)
    assert plan_outages(e, "b", "test", [], *short) == OutagePlan([], "explicit")
    with pytest.raises(ParamsError, match="sequence c has 0.500 s"):
        plan_outages(e, "c", "test", None, *short)


def _helix(n=300):
    """(t, s, ground truth): a 10 Hz climbing circle, s seconds since its start."""
    t = T0 + np.arange(n, dtype=np.int64) * (S // 10)
    s = np.arange(n) / 10.0
    yaw = 0.1 * s
    gt = Trajectory(t, np.c_[5 * np.sin(yaw), 5 * (1 - np.cos(yaw)), 0.1 * s],
                    Rotation.from_euler("z", yaw[:, None]).as_quat(), "gt")
    return t, s, gt


def test_in_outage_ape_is_the_mean_error_inside_the_spans_after_first_pose_alignment():
    n = 300
    t, s, gt = _helix(n)
    # estimate in another frame (rotated, shifted) with a growing error
    Rw = Rotation.from_euler("xyz", [0.1, -0.2, 0.7])
    p_est = Rw.apply(gt.xyz + 0.01 * s[:, None] ** 1.5 * np.array([1.0, -0.3, 0.2])) + np.array([3.0, -1.0, 2.0])
    q_est = (Rw * Rotation.from_quat(gt.quat)).as_quat()
    est = Trajectory(t, p_est, q_est, "est")
    spans = spans_ns([(5.0, 4.0), (20.0, 3.05)], int(t[0]))
    # direct: map the estimate's first pose onto the ground truth's, errors at the times inside [start, end)
    R = Rotation.from_quat(gt.quat[0]).as_matrix() @ Rotation.from_quat(q_est[0]).as_matrix().T
    err = np.linalg.norm(p_est @ R.T + (gt.xyz[0] - R @ p_est[0]) - gt.xyz, axis=1)
    rel = t - t[0]
    inside = ((rel >= 5 * S) & (rel < 9 * S)) | ((rel >= 20 * S) & (rel < 23.05 * S))
    assert inside.sum() == 40 + 31
    got = in_outage_ape(ape_errors(gt, est, "origin", 0.01), spans)
    assert got == pytest.approx(err[inside].mean(), rel=1e-9)
    assert got != pytest.approx(err.mean(), rel=1e-3)  # not the whole-sequence APE
    assert np.isnan(in_outage_ape(ape_errors(gt, est), spans_ns([(100.0, 1.0)], int(t[0]))))


def test_outage_drift_reads_only_the_error_grown_inside_each_span():
    """An estimate in another world frame that drifts outside the spans (carried into them) and at
    c m/s more inside them (from the last pose before each span): the drift is c times the mean time
    since the span's entry pose, whatever it carried in; in_outage_ape reads what was carried in."""
    from kiss_imu.eval.outages import outage_drift

    n = 300
    t, s, gt = _helix(n)
    spans = spans_ns([(5.0, 4.0), (20.0, 3.05)], int(t[0]))
    rel = (t - t[0]) / S
    c, u = 0.05, np.array([0.6, -0.8, 0.0])
    since = np.zeros(n)
    for a, d in ((5.0, 4.0), (20.0, 3.05)):
        inside = (rel >= a - 1e-9) & (rel < a + d - 1e-9)
        entry = np.flatnonzero(rel < a - 1e-9)[-1]
        since[inside] = rel[inside] - rel[entry]
    # drift carried into the spans (grown outside them only, from zero at the first pose): not the
    # outage's doing; inside, c m/s more since the entry pose
    outside = np.r_[0.0, np.cumsum(np.diff(rel) * (since[1:] == 0))]
    delta = 0.2 * outside[:, None] * np.array([1.0, -0.5, 0.25]) + c * since[:, None] * u
    Rw = Rotation.from_euler("xyz", [0.1, -0.2, 0.7])
    est = Trajectory(t, Rw.apply(gt.xyz + delta) + np.array([3.0, -1.0, 2.0]),
                     (Rw * Rotation.from_quat(gt.quat)).as_quat(), "est")
    inside = since > 0
    assert inside.sum() == 40 + 31
    assert outage_drift(gt, est, spans, 0.01) == pytest.approx(c * since[inside].mean(), rel=1e-9)
    assert in_outage_ape(ape_errors(gt, est, "origin", 0.01), spans) > 10 * outage_drift(gt, est, spans, 0.01)
    assert np.isnan(outage_drift(gt, est, spans_ns([(100.0, 1.0)], int(t[0])), 0.01))


def test_in_outage_ape_counts_a_pose_by_its_own_stamp_as_outage_drift_does():
    from kiss_imu.eval.outages import outage_drift, withheld_edges
    # Ground truth at 100 Hz; the estimate's poses 0.2 ms before the truth's 10 Hz stamps (a scan
    # stamp and the truth's grid need not agree). Each estimate pose pairs with the truth's next stamp.
    t_gt = T0 + np.arange(0, 20 * S + 1, S // 100, dtype=np.int64)
    xyz = np.column_stack([np.linspace(0, 20, len(t_gt)), np.zeros(len(t_gt)), np.zeros(len(t_gt))])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(t_gt), 1))
    gt = Trajectory(t_gt, xyz, q, "gt")
    pick = np.arange(10, len(t_gt), 10)
    t_est = t_gt[pick] - 200_000
    err_x = 0.01 * np.arange(len(pick))  # a growing error: each pose's own value
    est = Trajectory(t_est, xyz[pick] + np.column_stack([err_x, 0 * err_x, 0 * err_x]), q[pick], "est")
    spans = spans_ns([(5.0, 2.0)], T0)  # [5, 7) s: the estimate's poses at 5.0998 .. 6.9998 s
    inside = (t_est >= spans[0, 0]) & (t_est < spans[0, 1])
    assert inside.sum() == 20 and t_est[inside][0] - T0 == 5 * S + S // 10 - 200_000
    # the pose at 4.9998 s pairs with the truth at 5.0 s; its edge is not withheld and it is not inside
    assert not withheld_edges(t_est[:-1], t_est[1:], spans)[np.flatnonzero(t_est - T0 == 5 * S - 200_000)[0] - 1]
    first = err_x[0]  # first-pose alignment removes the first pose's error
    assert in_outage_ape(ape_errors(gt, est, "origin", 0.01), spans) == pytest.approx(
        np.abs(err_x[inside] - first).mean(), rel=1e-9)
    # the same poses as the drift since the span's entry (entry: the pose at 4.9998 s)
    entry = np.flatnonzero(t_est < spans[0, 0])[-1]
    assert outage_drift(gt, est, spans, 0.01) == pytest.approx(np.abs(err_x[inside] - err_x[entry]).mean(), rel=1e-9)
