"""The training loop: a step lowers the loss, bias/scale recovery, NaN handling, empty
label sets, determinism and resuming."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from kiss_imu.config.train import NetworkParams, TrainParams
from kiss_imu.errors import InputError
from kiss_imu.model.network import build_network, infer_stream, save_model
from kiss_imu.train.dataset import build_interval_set, split_indices
from kiss_imu.train.loop import fit, forward_batch, lr_at, train_step
from test_train_sim import simulate

torch.set_num_threads(1)
SMALL = NetworkParams(context=20, conv_channels=16, gru_hidden=16)


def _small_set(duration=8.0, **err):
    seq, true = simulate(duration_s=duration, **err)
    return build_interval_set([seq], SMALL.context), seq, true


def _params(**kw):
    # CPU: the determinism promised (and tested) is the CPU's
    base = dict(epochs=2, batch_size=16, val_fraction=0.25, network=SMALL, device="cpu")
    base.update(kw)
    return TrainParams(**base)


def _state(net):
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


def _split(ds, p):
    tr, va = split_indices(len(ds), p.val_fraction, p.data_ratio)
    return ds.subset(tr), ds.subset(va)


def test_one_step_lowers_the_loss_and_every_parameter_gets_a_gradient():
    ds, _, _ = _small_set(gyro_bias=(0.01, 0, 0), acc_bias=(0.1, 0, 0.1))
    p = _params(lr=1e-3)
    net = build_network(p.network, seed=0)
    opt = torch.optim.Adam(net.parameters(), lr=p.lr)
    batch = ds.subset(torch.arange(32))
    before, _ = forward_batch(net, batch, p.gravity, p.epsilon, torch.device("cpu"))
    assert train_step(net, opt, batch, p, torch.device("cpu"), [], 0) is not None
    for name, q in net.named_parameters():
        assert q.grad is not None and float(q.grad.abs().max()) > 0, name
    after, _ = forward_batch(net, batch, p.gravity, p.epsilon, torch.device("cpu"))
    assert float(after.detach().mean()) < float(before.detach().mean())


def test_learned_corrections_recover_a_constant_bias_and_scale_factor():
    """IMU errors are only a constant bias and scale factor, labels exact: the mean learned
    correction is within 20% of minus the mean error on every axis, and held-out
    IMU-only position errors drop tenfold."""
    err = dict(gyro_bias=(0.01, -0.02, 0.015), gyro_scale=0.02, acc_bias=(0.1, -0.15, 0.2), acc_scale=0.03)
    seq, true = simulate(duration_s=40.0, **err)
    # a loose initial density: this simulated unit's errors are far above any datasheet's noise
    p = TrainParams(epochs=8, batch_size=32, val_fraction=0.2, epsilon=1e-3, device="cpu",
                    network=NetworkParams(gyro_eta_init=1e-4, acc_eta_init=1e-2))
    ds = build_interval_set([seq], p.network.context)
    train, val = _split(ds, p)
    res = fit(train, val, p)
    sigma, _ = infer_stream(res.net, seq.imu)
    mean_err = (seq.imu - true).mean(0)
    assert np.all(np.abs(sigma.mean(0) + mean_err) < 0.2 * np.abs(mean_err)), (sigma.mean(0), -mean_err)
    first, best = res.curves[0], res.curves[res.metrics["best_epoch"] - 1]
    raw = build_network(p.network, p.seed)  # the untrained network corrects by ~0.1 m/s^2 only
    with torch.no_grad():
        _, parts = forward_batch(raw, val, p.gravity, p.epsilon, torch.device("cpu"))
    assert best["val_L_p"] < 0.1 * float(parts["L_p"].mean())
    assert best["val_loss"] < first["val_loss"]


def test_a_consumer_units_bias_needs_correction_units_at_its_turn_on_spread():
    """A 1.5 m/s^2 accelerometer bias (a consumer unit's turn-on spread is 0.5 m/s^2), exact labels,
    the same training twice: with the AirIMU unit of 0.1 m/s^2 the heads cannot get there within
    the run (Adam moves them by about lr per step) and some axis keeps more than 15 % of its bias
    (measured: 29 %); with the unit at the spread (what the train stage sets) every axis is within
    5 % (measured: 0.5 %), at least ten times closer."""
    err = dict(gyro_bias=(0.01, -0.02, 0.015), acc_bias=(0.9, -1.5, 1.2))
    seq, true = simulate(duration_s=40.0, **err)
    mean_err = (seq.imu - true).mean(0)[3:]
    left = {}
    for name, units in (("airimu", {}), ("spread", {"gyro_scale": 0.05, "acc_scale": 0.5})):
        p = TrainParams(epochs=8, batch_size=32, val_fraction=0.2, epsilon=1e-3, device="cpu",
                        network=NetworkParams(gyro_eta_init=1e-4, acc_eta_init=1e-2, **units))
        train, val = _split(build_interval_set([seq], p.network.context), p)
        sigma, _ = infer_stream(fit(train, val, p).net, seq.imu)
        left[name] = np.abs(sigma.mean(0)[3:] + mean_err) / np.abs(mean_err)
    assert left["airimu"].max() > 0.15, left
    assert left["spread"].max() < 0.05, left
    assert left["airimu"].max() > 10 * left["spread"].max(), left


def test_a_nan_batch_is_reported_and_skipped_without_touching_the_weights(caplog):
    ds, seq, _ = _small_set()
    row = int(ds.index[10][0]) + 3  # a sample inside interval 10
    ds.stream[row, 4] = float("nan")
    p = _params()
    net = build_network(p.network, seed=0)
    opt = torch.optim.Adam(net.parameters(), lr=p.lr)
    w0 = _state(net)
    sink: list[dict] = []
    with caplog.at_level(logging.WARNING, logger="kiss_imu.train.loop"):
        assert train_step(net, opt, ds.subset(torch.arange(8, 14)), p, torch.device("cpu"), sink, 0) is None
    assert all(torch.equal(w0[k], v) for k, v in net.state_dict().items())
    assert opt.state_dict()["state"] == {}
    t10 = int(ds.t_start_ns[10])
    assert {"epoch": 1, "what": "loss", "sequence": "sim", "t_start_ns": t10,
            "t_end_ns": int(ds.t_end_ns[10])} in sink
    assert f"sim at t = {t10 * 1e-9:.3f} s" in caplog.text and "skipped" in caplog.text

    # Over a whole run: exactly the samples whose window reaches the NaN before their last
    # step are reported (the GRU carries it forward, never back), weights stay finite.
    res = fit(*_split(ds, p), p)
    last = ds.index.masked_fill(~ds.mask, -1).max(1).values
    hit = (ds.win_start <= row) & (row <= last)
    train_ids, _ = split_indices(len(ds), p.val_fraction, p.data_ratio)
    expected = {int(ds.t_start_ns[b]) for b in train_ids if hit[b]}
    assert {r["t_start_ns"] for r in res.nonfinite} == expected and len(expected) >= 2
    assert res.metrics["skipped_batches"] >= p.epochs
    assert all(torch.isfinite(v).all() for v in res.net.state_dict().values())


def test_a_training_set_without_usable_labels_fails_clearly():
    seq, _ = simulate(duration_s=4.0)
    seq.states.t_i_ns[:] = seq.t_ns[-1] + 10  # every interval outside the IMU stream
    seq.states.t_j_ns[:] = seq.t_ns[-1] + 20
    ds = build_interval_set([seq], SMALL.context)
    assert len(ds) == 0 and ds.dropped == {"outside_imu": len(seq.states)}
    with pytest.raises(InputError, match=r"0 usable samples; expected at least train.min_intervals = 8 "
                                         r"\(dropped: \{'outside_imu': 29\}\)"):
        fit(ds, ds, _params())


def test_a_validation_set_with_no_finite_sample_never_picks_an_epoch():
    train, _, _ = _small_set(duration=6.0)
    val, _, _ = _small_set(duration=4.0)  # its own stream, so the training data stay finite
    val.stream[:] = float("nan")  # every validation window non-finite: no score, not a perfect 0
    p = _params()
    with pytest.raises(InputError, match=r"no usable epoch"):
        fit(train, val, p)


def test_an_epoch_with_some_non_finite_validation_samples_is_not_picked(caplog):
    train, _, _ = _small_set(duration=6.0)
    val, _, _ = _small_set(duration=4.0)
    n = len(val)
    val.stream[int(val.win_start[int(0.2 * n)]):] = float("nan")  # most windows non-finite, the first fifth not
    with caplog.at_level(logging.WARNING), pytest.raises(InputError, match=r"no usable epoch"):
        fit(train, val, _params())  # ranked on the finite fifth alone, an epoch would have been picked
    bad = [r for r in caplog.records if "validation samples have a non-finite loss" in r.getMessage()]
    assert len(bad) == 2 and f"of {n} validation samples" in bad[0].getMessage()
    # a clean validation set picks an epoch, and every curve row says it had no non-finite sample
    val, _, _ = _small_set(duration=4.0)
    res = fit(train, val, _params())
    assert [r["val_nonfinite"] for r in res.curves] == [0, 0] and res.metrics["best_epoch"] in (1, 2)


def test_zero_weight_samples_contribute_no_gradient():
    ds, _, _ = _small_set()
    p = _params()
    batch = ds.subset(torch.arange(12))
    net = build_network(p.network, seed=0)

    def grads(b, scale):
        net.zero_grad()
        total, _ = forward_batch(net, b, p.gravity, p.epsilon, torch.device("cpu"))
        (total.mean() * scale).backward()
        return [q.grad.clone() for q in net.parameters()]

    batch.weight[6:] = 0.0
    g_all = grads(batch, 1.0)
    g_first = grads(ds.subset(torch.arange(6)), 6 / 12)
    for a, b in zip(g_all, g_first):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-10)


def test_training_is_deterministic(tmp_path):
    ds, _, _ = _small_set()
    p = _params()
    a = fit(*_split(ds, p), p)
    b = fit(*_split(ds, p), p)
    c = fit(*_split(ds, p), _params(seed=1))
    for k, v in a.net.state_dict().items():
        assert torch.equal(v, b.net.state_dict()[k])
    assert not torch.equal(a.net.sigma_head.weight, c.net.sigma_head.weight)
    assert a.curves == b.curves and a.metrics == b.metrics
    save_model(a.net, tmp_path / "a.pt")
    save_model(b.net, tmp_path / "b.pt")
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()


class _Interrupt(Exception):
    pass


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_an_interrupted_run_resumes_to_the_same_result(tmp_path, schedule):
    ds, _, _ = _small_set()
    p = _params(epochs=3, lr_schedule=schedule)
    fresh = fit(*_split(ds, p), p)
    ckpt = tmp_path / "checkpoint.pt"

    def stop_after_one(epoch):
        if epoch == 1:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        fit(*_split(ds, p), p, checkpoint=ckpt, on_epoch_end=stop_after_one)
    assert ckpt.exists()
    epochs_run = []
    resumed = fit(*_split(ds, p), p, checkpoint=ckpt, on_epoch_end=epochs_run.append)
    assert epochs_run == [2, 3]  # epoch 1 came from the checkpoint
    for k, v in fresh.net.state_dict().items():
        assert torch.equal(v, resumed.net.state_dict()[k])
    assert fresh.curves == resumed.curves

    # A checkpoint of other params is not resumed: the run equals a fresh one with them.
    other = _params(epochs=3, lr=1e-2, lr_schedule=schedule)
    epochs_run.clear()
    res = fit(*_split(ds, other), other, checkpoint=ckpt, on_epoch_end=epochs_run.append)
    assert epochs_run == [1, 2, 3]
    ref = fit(*_split(ds, other), other)
    assert all(torch.equal(v, ref.net.state_dict()[k]) for k, v in res.net.state_dict().items())


def test_the_cosine_schedule_anneals_from_lr_to_its_final_share():
    p = _params(lr=4e-3, lr_schedule="cosine", lr_final_ratio=0.25)
    assert lr_at(p, 0.0) == pytest.approx(4e-3)
    assert lr_at(p, 0.5) == pytest.approx((4e-3 + 1e-3) / 2)
    assert lr_at(p, 1.0) == pytest.approx(1e-3)
    grid = [lr_at(p, x) for x in np.linspace(0, 1, 50)]
    assert all(a > b for a, b in zip(grid, grid[1:]))
    assert lr_at(_params(lr=4e-3), 0.7) == 4e-3  # constant: the lr everywhere


def test_every_step_of_a_cosine_run_uses_the_scheduled_lr(monkeypatch):
    """The lr each step sees, recorded from the optimiser, against the closed form over the
    run's steps: half a cosine from lr towards zero, step k of n at progress k / n."""
    import kiss_imu.train.loop as loop

    ds, _, _ = _small_set()
    p = _params(epochs=3, lr=2e-3, lr_schedule="cosine")
    seen = []
    real_step = loop.train_step

    def spy(net, opt, batch, *a, **kw):
        seen.append(opt.param_groups[0]["lr"])
        return real_step(net, opt, batch, *a, **kw)

    monkeypatch.setattr(loop, "train_step", spy)
    train_set, val_set = _split(ds, p)
    fit(train_set, val_set, p)
    n = 3 * int(np.ceil(len(train_set) / p.batch_size))
    expected = 2e-3 * 0.5 * (1 + np.cos(np.pi * np.arange(n) / n))
    np.testing.assert_allclose(seen, expected, rtol=1e-12)
    assert seen[0] == 2e-3 and all(a > b for a, b in zip(seen, seen[1:]))
