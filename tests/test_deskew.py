"""Closed-form sweep deskewing (lidar.transforms.deskew) against per-point SE(3) exponentials."""

import numpy as np
import pytest

from kiss_imu import lie
from kiss_imu.lidar.transforms import deskew


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e-7, 0.0])
def test_closed_form_deskew_equals_per_point_exponentials(scale):
    """Small and zero rotations included (the Taylor branches of the closed form)."""
    rng = np.random.default_rng(7)
    xi = np.r_[rng.normal(size=3) * 0.4 * scale, rng.normal(size=3)]
    delta = lie.se3_exp(xi)
    s = rng.uniform(0, 1, 300)
    xyz = rng.uniform(-30, 30, (300, 3))
    T = lie.se3_exp((s - 1.0)[:, None] * lie.se3_log(delta))
    want = np.einsum("nij,nj->ni", T[:, :3, :3], xyz) + T[:, :3, 3]
    np.testing.assert_allclose(deskew(xyz, s, delta), want, atol=1e-11)
