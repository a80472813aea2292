"""benchmarks/label_parts.py's swaps: each one takes exactly its part of the label states from the
truth and leaves the rest as labelled, in consistent frames (closed forms on random states)."""

import copy
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import label_parts as lp  # noqa: E402

from kiss_imu.train.dataset import EdgeStates  # noqa: E402

N = 40


def _states(seed: int) -> EdgeStates:
    rng = np.random.default_rng(seed)
    R_i, R_j = (Rotation.random(N, random_state=seed + k).as_matrix() for k in (1, 2))
    v = [rng.normal(size=(N, 3)) for _ in range(4)]
    return EdgeStates(np.arange(N), np.arange(N) + 1, R_i, v[0], v[1], R_j, v[2], v[3], np.ones(N, bool))


def _body(R, v):
    return np.einsum("nji,nj->ni", R, v)


@pytest.fixture
def states():
    labels, truth = _states(0), _states(1)
    truth.usable[[3, 17]] = False
    return labels, truth


def test_tilt_takes_the_truths_gravity_direction_and_keeps_the_labels_yaw(states):
    labels, truth = states
    out = lp.swap_part(copy.deepcopy(labels), truth, "tilt")
    z = np.array([0.0, 0.0, 1.0])
    for R_out, R_lab, R_gt in ((out.R_i, labels.R_i, truth.R_i), (out.R_j, labels.R_j, truth.R_j)):
        np.testing.assert_allclose(_body(R_out, np.broadcast_to(z, (N, 3))), _body(R_gt, np.broadcast_to(z, (N, 3))),
                                   atol=1e-12)
        yaw = [Rotation.from_matrix(R).as_euler("ZYX")[:, 0] for R in (R_out, R_lab)]
        np.testing.assert_allclose(np.angle(np.exp(1j * (yaw[0] - yaw[1]))), 0.0, atol=1e-12)
    np.testing.assert_array_equal(out.v_i, labels.v_i)
    np.testing.assert_array_equal(out.p_j, labels.p_j)
    assert out.usable.sum() == N - 2 and not out.usable[3] and not out.usable[17]


def test_velocity_is_the_truths_in_the_body_frame_under_the_labels_attitude(states):
    labels, truth = states
    out = lp.swap_part(copy.deepcopy(labels), truth, "velocity")
    np.testing.assert_allclose(_body(out.R_i, out.v_i), _body(truth.R_i, truth.v_i), atol=1e-12)
    np.testing.assert_allclose(_body(out.R_j, out.v_j), _body(truth.R_j, truth.v_j), atol=1e-12)
    np.testing.assert_array_equal(out.R_i, labels.R_i)
    np.testing.assert_array_equal(out.p_j, labels.p_j)


def test_relative_pose_is_the_truths_from_the_labelled_start(states):
    labels, truth = states
    out = lp.swap_part(copy.deepcopy(labels), truth, "relative")
    rel = lambda s: (np.einsum("nji,njk->nik", s.R_i, s.R_j), _body(s.R_i, s.p_j - s.p_i))  # noqa: E731
    for a, b in zip(rel(out), rel(truth)):
        np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_array_equal(out.R_i, labels.R_i)
    np.testing.assert_array_equal(out.p_i, labels.p_i)
    np.testing.assert_array_equal(out.v_j, labels.v_j)


def test_pose_is_the_truths_with_the_labels_body_velocity(states):
    labels, truth = states
    out = lp.swap_part(copy.deepcopy(labels), truth, "pose")
    for k in ("R_i", "p_i", "R_j", "p_j"):
        np.testing.assert_array_equal(getattr(out, k), getattr(truth, k))
    np.testing.assert_allclose(_body(out.R_j, out.v_j), _body(labels.R_j, labels.v_j), atol=1e-12)
    np.testing.assert_allclose(_body(out.R_i, out.v_i), _body(labels.R_i, labels.v_i), atol=1e-12)


def test_labelled_changes_nothing_but_usability_and_an_unknown_part_is_refused(states):
    labels, truth = states
    out = lp.swap_part(copy.deepcopy(labels), truth, "labelled")
    for k in ("R_i", "v_i", "p_i", "R_j", "v_j", "p_j"):
        np.testing.assert_array_equal(getattr(out, k), getattr(labels, k))
    with pytest.raises(SystemExit, match="expected some of"):
        lp.swap_part(copy.deepcopy(labels), truth, "bias")


def test_truth_takes_every_state_and_keeps_the_truths_unusable_intervals_out(states):
    labels, truth = states
    out = lp.swap_part(copy.deepcopy(labels), truth, "truth")
    for k in ("R_i", "v_i", "p_i", "R_j", "v_j", "p_j"):
        np.testing.assert_array_equal(getattr(out, k), getattr(truth, k))
    assert not out.usable[[3, 17]].any() and out.usable.sum() == N - 2
