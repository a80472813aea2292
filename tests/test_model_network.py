"""The CNN-GRU network: causality, output scales and floor, serialisation, stream inference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from kiss_imu.config.train import NetworkParams
from kiss_imu.errors import ArtifactError
from kiss_imu.model.network import build_network, infer_stream, load_model, save_model


def _imu(rng, n):
    m = np.zeros((n, 6))
    m[:, :3] = rng.normal(0, 0.5, (n, 3))
    m[:, 3:] = rng.normal(0, 2.0, (n, 3)) + [0, 0, 9.81]
    return m


def test_outputs_are_causal():
    """Changing sample k changes no output before k, and does change outputs from k on."""
    net = build_network(NetworkParams(), seed=1)
    x = torch.from_numpy(_imu(np.random.default_rng(0), 80)).float()[None]
    s0, e0 = net(x)
    y = x.clone()
    y[0, 40] += 1.0
    s1, e1 = net(y)
    assert torch.equal(s0[0, :40], s1[0, :40]) and torch.equal(e0[0, :40], e1[0, :40])
    assert (s0[0, 40:] - s1[0, 40:]).abs().max() > 1e-6


def test_initial_scales_match_the_airimu_convention():
    """At init corrections are of order 1 deg/s and 0.1 m/s^2 but not above (RMS between a
    twentieth of the head scale and the scale: the raw IMU is not swamped), and eta is
    near its initial density (within a factor 1.5) everywhere."""
    c = NetworkParams(gyro_eta_init=1e-4, acc_eta_init=1e-2)
    net = build_network(c, seed=0)
    x = torch.from_numpy(_imu(np.random.default_rng(1), 2000)).float().reshape(20, 100, 6)
    with torch.no_grad():
        s, e = net(x)
    rms_g = s[..., :3].pow(2).mean().sqrt().item()
    rms_a = s[..., 3:].pow(2).mean().sqrt().item()
    assert c.gyro_scale / 20 < rms_g < c.gyro_scale
    assert c.acc_scale / 20 < rms_a < c.acc_scale
    ratio_g = e[..., :3] / c.gyro_eta_init
    ratio_a = e[..., 3:] / c.acc_eta_init
    assert ratio_g.min() > 1 / 1.5 and ratio_g.max() < 1.5
    assert ratio_a.min() > 1 / 1.5 and ratio_a.max() < 1.5


def test_eta_is_positive_and_floored_even_for_extreme_head_outputs():
    c = NetworkParams(gyro_eta_init=1e-4, acc_eta_init=1e-2, gyro_eta_floor=1e-9, acc_eta_floor=1e-7,
                      eta_log_range=12.0)
    net = build_network(c, seed=0)
    with torch.no_grad():
        net.eta_head.bias.fill_(-1e4)
    with torch.no_grad():
        _, e = net(torch.from_numpy(_imu(np.random.default_rng(2), 50)).float()[None])
    expect_g = c.gyro_eta_init * math.exp(-12.0) + c.gyro_eta_floor
    expect_a = c.acc_eta_init * math.exp(-12.0) + c.acc_eta_floor
    np.testing.assert_allclose(e[0, :, :3].numpy(), expect_g, rtol=1e-5)
    np.testing.assert_allclose(e[0, :, 3:].numpy(), expect_a, rtol=1e-5)


def test_seed_fixes_weights_and_leaves_global_rng_alone():
    torch.manual_seed(123)
    before = torch.rand(3)
    torch.manual_seed(123)
    a = build_network(NetworkParams(), seed=7)
    after = torch.rand(3)
    b = build_network(NetworkParams(), seed=7)
    c = build_network(NetworkParams(), seed=8)
    assert torch.equal(before, after)
    for (k, va), vb, vc in zip(a.state_dict().items(), b.state_dict().values(), c.state_dict().values()):
        assert torch.equal(va, vb)
    assert not torch.equal(a.sigma_head.weight, c.sigma_head.weight)


def test_save_load_round_trip_is_exact_and_byte_reproducible(tmp_path):
    c = NetworkParams(context=17, gru_hidden=12, conv_channels=8)
    net = build_network(c, seed=3)
    save_model(net, tmp_path / "a.pt", extra={"variant": "gmm"})
    save_model(build_network(c, seed=3), tmp_path / "b.pt", extra={"variant": "gmm"})
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()
    loaded, extra = load_model(tmp_path / "a.pt")
    assert extra == {"variant": "gmm"} and loaded.config == c
    x = torch.from_numpy(_imu(np.random.default_rng(4), 60)).float()[None]
    net.eval()
    for u, v in zip(net(x), loaded(x)):
        assert torch.equal(u, v)


def test_load_model_names_the_file_on_bad_input(tmp_path):
    bad = tmp_path / "model.pt"
    torch.save({"format": "something-else"}, bad)
    with pytest.raises(ArtifactError, match=r"model .*model\.pt: format 'something-else'"):
        load_model(bad)
    with pytest.raises(ArtifactError, match="does not exist"):
        load_model(tmp_path / "missing.pt")


def test_forward_rejects_wrong_shapes():
    net = build_network(NetworkParams(), seed=0)
    with pytest.raises(ValueError, match=r"\(batch, time, 6\)"):
        net(torch.zeros(10, 6))


def test_infer_stream_equals_windowed_forward_and_is_causal():
    """Each output equals the network run on its chunk's window (context before it,
    first sample repeated before the stream), and later samples never change it."""
    c = NetworkParams(context=10)
    net = build_network(c, seed=5)
    imu = _imu(np.random.default_rng(5), 95)
    sig, eta = infer_stream(net, imu, chunk=20)
    assert sig.shape == (95, 6) and eta.shape == (95, 6)
    for start in (0, 40, 80):
        lo = start - c.context
        win = np.stack([imu[max(k, 0)] for k in range(lo, min(start + 20, 95))])
        with torch.no_grad():
            s, e = net(torch.from_numpy(win).float()[None])
        n = min(20, 95 - start)
        np.testing.assert_allclose(sig[start:start + n], s[0, c.context:c.context + n].double().numpy(), atol=1e-6)
        np.testing.assert_allclose(eta[start:start + n], e[0, c.context:c.context + n].double().numpy(), rtol=1e-5)
    imu2 = imu.copy()
    imu2[60:] += 3.0
    sig2, _ = infer_stream(net, imu2, chunk=20)
    np.testing.assert_array_equal(sig[:60], sig2[:60])


def test_unset_eta_init_starts_at_a_generic_units_noise_model():
    """Unset (the default), eta starts at a MEMS unit's datasheet densities; the train stage replaces
    them with the dataset's own noise model (tests/test_train_stage.py)."""
    from kiss_imu.config.dataset import GENERIC_MEMS
    net = build_network(NetworkParams(), seed=0)
    np.testing.assert_allclose(net.eta_init.numpy(), [GENERIC_MEMS["gyro_noise_density"] ** 2] * 3
                               + [GENERIC_MEMS["accel_noise_density"] ** 2] * 3)
