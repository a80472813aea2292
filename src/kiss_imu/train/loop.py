"""The training loop: seeded, deterministic on CPU, resumable, NaN-safe.

Per batch of samples (paper Fig. 2a / 3): the network sees each sample's IMU window,
its corrections are added to the raw measurements (eq. 2), the corrected steps are
preintegrated with the learned noise densities (eq. 3, 5), propagated from the start
state (eq. 4) and scored against the label state (eq. 8-10, 13-14).

Determinism: weights come from `seed`, the batch order of epoch e from
default_rng([seed, e]); a resumed run therefore continues exactly as an uninterrupted
one. Batches with a non-finite loss or gradient are reported (sequence and time) and
skipped without touching the weights or the optimiser state.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from kiss_imu import imu as imu_math
from kiss_imu.config.train import TrainParams
from kiss_imu.errors import InputError
from kiss_imu.io.artifacts import atomic_path
from kiss_imu.model.device import pick_device
from kiss_imu.model.network import ImuNet, build_network
from kiss_imu.train.dataset import IntervalSet
from kiss_imu.train.losses import COMPONENTS, interval_losses, state_residuals

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "kiss_imu.train.checkpoint/2"  # 2: curves gained val_nonfinite
# How many non-finite samples are listed per report (all are counted).
_MAX_LISTED = 5


def corrected_steps(data: IntervalSet, sigma: torch.Tensor, eta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The corrected measurement (eq. 2) and the noise density of every step, (B,K,6) both, from the
    network's outputs over each sample's window (B,W,6)."""
    pos = (data.index - data.win_start[:, None])[..., None].expand(-1, -1, 6)
    corrected = data.stream[data.index] + torch.gather(sigma, 1, pos)
    if data.frac is not None:
        # The graph integrates the corrected stream with midpoint steps (pgo.integration): the loss
        # must too, or the network learns to undo the hold's own error, which the graph then adds.
        nxt = data.stream[data.index + 1] + torch.gather(sigma, 1, pos + 1)
        corrected = corrected + data.frac[..., None] * (nxt - corrected)
    return corrected, torch.gather(eta, 1, pos)


def forward_batch(net: ImuNet, data: IntervalSet, gravity: float, epsilon: float, device: torch.device
                  ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Per-sample losses (B,) and their parts for one batch (a subset of the set)."""
    W = data.window
    rows = data.win_start[:, None] + torch.arange(W)
    win = data.stream[rows]  # (B, W, 6) float64 raw IMU
    sigma, eta = net(win.to(device=device, dtype=torch.float32))
    # The preintegration runs in float64 on the CPU, where the shared IMU module lives.
    corrected, eta_k = corrected_steps(data, sigma.double().cpu(), eta.double().cpu())
    var = imu_math.density_to_variance(eta_k, data.dt)
    pre = imu_math.preintegrate(corrected[..., :3], corrected[..., 3:], data.dt, data.mask,
                                var[..., :3], var[..., 3:],
                                integration="midpoint" if data.frac is not None else "zoh")
    R_hat, v_hat, p_hat = imu_math.propagate(data.R_i, data.v_i, data.p_i, pre, (0.0, 0.0, -gravity))
    res = state_residuals(data.R_i, R_hat, v_hat, p_hat, data.R_j, data.v_j, data.p_j)
    return interval_losses(res, pre.cov, data.weight, epsilon)


@dataclass
class TrainResult:
    net: ImuNet  # holds the best-validation weights
    curves: list[dict]
    metrics: dict
    nonfinite: list[dict] = field(default_factory=list)


def evaluate(net: ImuNet, data: IntervalSet, p: TrainParams, device: torch.device) -> dict[str, float]:
    """Mean loss and parts over a set, without gradients (non-finite samples excluded, counted)."""
    if len(data) == 0:
        return {}
    net.eval()
    sums = {k: 0.0 for k in ("loss",) + COMPONENTS}
    n_ok = 0
    with torch.no_grad():
        for b in range(0, len(data), p.batch_size):
            sub = data.subset(torch.arange(b, min(b + p.batch_size, len(data))))
            total, parts = forward_batch(net, sub, p.gravity, p.epsilon, device)
            ok = torch.isfinite(total)
            for k, v in parts.items():
                ok &= torch.isfinite(v)
            n_ok += int(ok.sum())
            sums["loss"] += float(total[ok].sum())
            for k, v in parts.items():
                sums[k] += float(v[ok].sum())
    net.train()
    # No finite sample is no score at all (NaN), not a perfect one.
    out = {k: v / n_ok if n_ok else float("nan") for k, v in sums.items()}
    out["nonfinite"] = len(data) - n_ok
    return out


def lr_at(p: TrainParams, progress: float) -> float:
    """The learning rate at `progress` in [0, 1) of the run (epochs done, fractions included).

    Computed from the position alone, so a resumed run continues on the same schedule with no
    scheduler state to checkpoint. cosine: half a cosine from lr down towards lr_final_ratio x lr,
    the first step at the full lr.
    """
    if p.lr_schedule == "constant":
        return p.lr
    low = p.lr * p.lr_final_ratio
    return low + 0.5 * (p.lr - low) * (1.0 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))


def run_fingerprint(params: TrainParams, train_set: IntervalSet, val_set: IntervalSet) -> str:
    """What a checkpoint must match to be resumed: the params and the data."""
    h = hashlib.sha256(json.dumps(params.model_dump(), sort_keys=True).encode())
    h.update(train_set.fingerprint().encode())
    h.update(val_set.fingerprint().encode())
    return h.hexdigest()


def _save_checkpoint(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


def _load_checkpoint(path: Path | None, fingerprint: str) -> dict | None:
    if path is None or not path.exists():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a torn or foreign file: start over rather than fail
        log.warning("checkpoint %s unreadable (%s); training from scratch", path, exc)
        return None
    if state.get("format") != CHECKPOINT_FORMAT or state.get("fingerprint") != fingerprint:
        log.info("checkpoint %s is for other params or data; training from scratch", path)
        return None
    return state


Refresher = Callable[[ImuNet, int], tuple[IntervalSet, IntervalSet, float]]
# A refresher that carries state from one refresh to the next (the previous PGO solution as warm
# start, the sources in use) also has state() -> picklable and restore(state): the checkpoint keeps
# it, so a resumed run refreshes from where the interrupted one was, not from the select stage.


def fit(train_set: IntervalSet, val_set: IntervalSet, params: TrainParams, *, checkpoint: Path | None = None,
        progress: bool = False, refresh: Refresher | None = None,
        on_epoch_end: Callable[[int], None] | None = None) -> TrainResult:
    """Train a network on `train_set`, choosing the epoch with the lowest validation loss.

    checkpoint: file written after every epoch; a later call with the same params and data
    resumes from it. refresh(net, epoch) -> (train_set, val_set, share of labels that
    switched source), called every `params.refresh_every` epochs. on_epoch_end(epoch) runs
    after each epoch's checkpoint (tests use it to interrupt a run).
    """
    p = params
    if len(train_set) < p.min_intervals:
        raise InputError(f"training set has {len(train_set)} usable samples; expected at least "
                         f"train.min_intervals = {p.min_intervals} (dropped: {train_set.dropped})")
    device = pick_device(p.device)
    net = build_network(p.network, p.seed).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=p.lr, weight_decay=p.weight_decay)
    fingerprint = run_fingerprint(p, train_set, val_set)
    curves: list[dict] = []
    nonfinite: list[dict] = []
    best = {"epoch": -1, "loss": math.inf, "state": None}
    start_epoch = 0
    state = _load_checkpoint(checkpoint, fingerprint)
    if state is not None:
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        curves, nonfinite, best = state["curves"], state["nonfinite"], state["best"]
        start_epoch = state["epoch"]
        if state.get("train_set") is not None:
            train_set, val_set = state["train_set"], state["val_set"]
        if state.get("refresh_state") is not None and hasattr(refresh, "restore"):
            refresh.restore(state["refresh_state"])
        log.info("resuming from %s after epoch %d", checkpoint, start_epoch)

    skipped_total = sum(c["skipped_batches"] for c in curves)
    for epoch in range(start_epoch, p.epochs):
        switched = None  # no refresh this epoch (empty in curves.csv)
        refreshed = False
        if refresh is not None and p.refresh_every > 0 and epoch > 0 and epoch % p.refresh_every == 0:
            train_set, val_set, switched = refresh(net, epoch)
            refreshed = True
            # Validation losses against the old labels do not rank epochs against the new ones.
            best = {"epoch": -1, "loss": math.inf, "state": None}
        rng = np.random.default_rng([p.seed, epoch])
        order = torch.from_numpy(rng.permutation(len(train_set)))
        n_batches = math.ceil(len(train_set) / p.batch_size)
        sums = {k: 0.0 for k in ("loss",) + COMPONENTS}
        n_used, skipped = 0, 0
        t0 = time.perf_counter()
        bar = tqdm(range(n_batches), desc=f"train epoch {epoch + 1}/{p.epochs}", disable=not progress,
                   leave=False, unit="batch")
        for b in bar:
            ids = order[b * p.batch_size:(b + 1) * p.batch_size]
            sub = train_set.subset(ids)
            for group in opt.param_groups:
                group["lr"] = lr_at(p, (epoch + b / n_batches) / p.epochs)
            step = train_step(net, opt, sub, p, device, nonfinite, epoch)
            if step is None:
                skipped += 1
                continue
            loss, parts = step
            n = len(sub)
            n_used += n
            sums["loss"] += loss * n
            for k, v in parts.items():
                sums[k] += v
            elapsed = time.perf_counter() - t0
            bar.set_postfix(loss=f"{loss:.4g}", ips=f"{n_used / max(elapsed, 1e-9):.0f}/s")
        bar.close()
        skipped_total += skipped
        elapsed = time.perf_counter() - t0
        val = evaluate(net, val_set, p, device)
        row = {"epoch": epoch + 1, "train_loss": sums["loss"] / max(n_used, 1)}
        row.update({f"train_{k}": sums[k] / max(n_used, 1) for k in COMPONENTS})
        row["val_loss"] = val.get("loss", float("nan"))
        row.update({f"val_{k}": val.get(k, float("nan")) for k in COMPONENTS})
        row["val_nonfinite"] = int(val.get("nonfinite", 0))
        row["skipped_batches"] = skipped
        row["label_switch_share"] = switched
        row["refreshed"] = refreshed
        curves.append(row)
        # Validation picks the checkpoint; without a validation set the last epoch wins.
        score = row["val_loss"] if len(val_set) else -epoch
        if row["val_nonfinite"]:
            # The mean over the finite rest would rank epochs on different samples: such an epoch
            # is not a candidate (a diverged network, or inputs the dataset should have dropped).
            log.warning("epoch %d/%d: %d of %d validation samples have a non-finite loss; the epoch is not "
                        "a checkpoint candidate", epoch + 1, p.epochs, row["val_nonfinite"], len(val_set))
            score = float("nan")
        if n_used and math.isfinite(score) and score < best["loss"]:
            best = {"epoch": epoch + 1, "loss": score,
                    "state": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}}
        log.info("epoch %d/%d: train loss %.5g, val loss %.5g, %d batches skipped, %.0f samples/s",
                 epoch + 1, p.epochs, row["train_loss"], row["val_loss"], skipped, n_used / max(elapsed, 1e-9))
        if checkpoint is not None:
            _save_checkpoint(checkpoint, {
                "format": CHECKPOINT_FORMAT, "fingerprint": fingerprint, "epoch": epoch + 1,
                "net": net.state_dict(), "opt": opt.state_dict(), "curves": curves, "nonfinite": nonfinite,
                "best": best, "train_set": train_set if state_has_refresh(curves) else None,
                "val_set": val_set if state_has_refresh(curves) else None,
                "refresh_state": refresh.state() if state_has_refresh(curves) and hasattr(refresh, "state") else None})
        if on_epoch_end is not None:
            on_epoch_end(epoch + 1)

    if best["state"] is None:
        raise InputError(f"training produced no usable epoch since the last label refresh: every batch was "
                         f"non-finite or the validation loss never was finite ({skipped_total} batches skipped; "
                         f"first non-finite: {nonfinite[:1]})")
    net.load_state_dict(best["state"])
    net.eval()
    last = curves[-1]
    best_row = curves[best["epoch"] - 1]
    metrics = {
        "epochs": p.epochs, "best_epoch": best["epoch"],
        "best_val_loss": best_row["val_loss"], "final_train_loss": last["train_loss"],
        "n_train": len(train_set), "n_val": len(val_set),
        "skipped_batches": skipped_total, "nonfinite_samples": len(nonfinite),
        "dropped": dict(train_set.dropped),
    }
    metrics.update({f"best_val_{k}": best_row[f"val_{k}"] for k in COMPONENTS})
    return TrainResult(net=net, curves=curves, metrics=metrics, nonfinite=nonfinite)


def train_step(net: ImuNet, opt: torch.optim.Optimizer, batch: IntervalSet, p: TrainParams,
               device: torch.device, sink: list[dict], epoch: int) -> tuple[float, dict[str, float]] | None:
    """One optimisation step -> (mean loss, summed parts), or None when the batch was
    non-finite (loss or gradient): then it is reported into `sink` and the weights and
    optimiser state are left exactly as they were."""
    total, parts = forward_batch(net, batch, p.gravity, p.epsilon, device)
    bad = ~torch.isfinite(total)
    for v in parts.values():
        bad |= ~torch.isfinite(v)
    if bool(bad.any()):
        _report(sink, batch, torch.nonzero(bad).flatten(), epoch, "loss")
        return None
    loss = total.mean()
    opt.zero_grad(set_to_none=True)
    loss.backward()
    grads = [q.grad for q in net.parameters() if q.grad is not None]
    if not all(bool(torch.isfinite(g).all()) for g in grads):
        _report(sink, batch, torch.arange(len(batch)), epoch, "gradient")
        opt.zero_grad(set_to_none=True)
        return None
    if p.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(net.parameters(), p.grad_clip)
    opt.step()
    return float(loss.detach()), {k: float(v.detach().sum()) for k, v in parts.items()}


def state_has_refresh(curves: list[dict]) -> bool:
    return any(c.get("refreshed") for c in curves)


def _report(sink: list[dict], sub: IntervalSet, bad: torch.Tensor, epoch: int, what: str) -> None:
    listed = [sub.describe(int(b)) for b in bad[:_MAX_LISTED]]
    more = f" and {len(bad) - _MAX_LISTED} more" if len(bad) > _MAX_LISTED else ""
    log.warning("epoch %d: non-finite %s in %d sample(s): %s%s; batch skipped, weights unchanged",
                epoch + 1, what, len(bad), "; ".join(listed), more)
    for b in bad:
        b = int(b)
        sink.append({"epoch": epoch + 1, "what": what, "sequence": sub.names[int(sub.seq[b])],
                     "t_start_ns": int(sub.t_start_ns[b]), "t_end_ns": int(sub.t_end_ns[b])})
