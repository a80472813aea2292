"""The CNN-GRU IMU network (paper Fig. 3, eq. 1): per-sample corrections and uncertainties.

For every raw sample m_k = [omega_k, alpha_k] the network outputs a correction sigma_k (6,
added to the measurement, eq. 2) and a noise density eta_k (6, positive, with a floor;
the per-step variance is eta_k / dt, paper eq. 5).

Causality: convolutions are left-padded and the GRU runs forwards, so output k depends on
samples <= k only. With 10-40 samples per scan interval that is too little history, so
every interval is fed with `context` preceding samples (training and inference alike,
see `infer_stream`); the GRU starts from a zero state at the window's first sample.

Output scales follow the AirIMU family: the correction heads are multiplied by
`gyro_scale` (1 deg/s) and `acc_scale` (0.1 m/s^2), or by the unit's turn-on bias spread where
the train stage finds that larger, so an untrained network corrects by that order; eta starts at `*_eta_init` (log-space head, bias 0) and never drops below the
floor. A linear path from the measurement to the correction, zero at init, lets the
network express scale-factor errors exactly.
"""

from __future__ import annotations

import io
import logging
import math
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from kiss_imu.config.dataset import GENERIC_MEMS

from kiss_imu.config.train import NetworkParams
from kiss_imu.errors import ArtifactError
from kiss_imu.io.artifacts import atomic_path

log = logging.getLogger(__name__)

FORMAT = "kiss_imu.ImuNet/1"
# Inputs are divided by these so both halves are of order one (gravity dominates acc).
_GYRO_NORM = 1.0  # rad/s
_ACC_NORM = 9.81  # m/s^2


class _CausalConv(nn.Module):
    def __init__(self, c_in: int, c_out: int, kernel: int):
        super().__init__()
        self.pad = kernel - 1
        self.conv = nn.Conv1d(c_in, c_out, kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C, T)
        return self.conv(nn.functional.pad(x, (self.pad, 0)))


class ImuNet(nn.Module):
    """m (B, T, 6) float32 [gx gy gz ax ay az] -> sigma (B, T, 6), eta (B, T, 6)."""

    def __init__(self, config: NetworkParams):
        super().__init__()
        self.config = config
        c = config
        layers: list[nn.Module] = []
        c_in = 6
        for _ in range(c.conv_layers):
            layers += [_CausalConv(c_in, c.conv_channels, c.conv_kernel), nn.GELU()]
            c_in = c.conv_channels
        self.encoder = nn.Sequential(*layers)
        self.gru = nn.GRU(c.conv_channels, c.gru_hidden, num_layers=c.gru_layers, batch_first=True)
        self.sigma_head = nn.Linear(c.gru_hidden, 6)
        self.sigma_skip = nn.Linear(6, 6, bias=False)
        self.eta_head = nn.Linear(c.gru_hidden, 6)
        nn.init.zeros_(self.sigma_skip.weight)
        # Small eta weights: eta starts near eta_init everywhere instead of spread by decades.
        nn.init.normal_(self.eta_head.weight, std=0.01)
        nn.init.zeros_(self.eta_head.bias)
        self.register_buffer("in_scale", torch.tensor([1 / _GYRO_NORM] * 3 + [1 / _ACC_NORM] * 3))
        self.register_buffer("out_scale", torch.tensor([c.gyro_scale] * 3 + [c.acc_scale] * 3))
        # Unset: a generic MEMS unit's densities (the train stage sets the dataset's noise model).
        g0 = c.gyro_eta_init if c.gyro_eta_init is not None else GENERIC_MEMS["gyro_noise_density"] ** 2
        a0 = c.acc_eta_init if c.acc_eta_init is not None else GENERIC_MEMS["accel_noise_density"] ** 2
        self.register_buffer("eta_init", torch.tensor([g0] * 3 + [a0] * 3))
        self.register_buffer("eta_floor", torch.tensor([c.gyro_eta_floor] * 3 + [c.acc_eta_floor] * 3))

    def forward(self, m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if m.ndim != 3 or m.shape[-1] != 6:
            raise ValueError(f"ImuNet expects (batch, time, 6) IMU samples, got shape {tuple(m.shape)}")
        x = m * self.in_scale
        h = self.encoder(x.transpose(1, 2)).transpose(1, 2)
        h, _ = self.gru(h)
        sigma = (self.sigma_head(h) + self.sigma_skip(x)) * self.out_scale
        u = self.eta_head(h).clamp(-self.config.eta_log_range, self.config.eta_log_range)
        eta = self.eta_init * torch.exp(u) + self.eta_floor
        return sigma, eta


def build_network(config: NetworkParams, seed: int) -> ImuNet:
    """A freshly initialised network; the seed alone fixes the weights (global RNG untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return ImuNet(config)


@torch.no_grad()
def infer_stream(net: ImuNet, imu: np.ndarray, chunk: int = 20, batch: int = 4096
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Causal corrections for a whole IMU stream (N, 6) -> sigma (N, 6), eta (N, 6) float64.

    Samples are processed in chunks of `chunk`, each preceded by `context` earlier samples
    (the first sample repeated before the stream's start), as in training. Output k thus
    depends on samples k - context - chunk + 1 .. k only; a streaming user keeps that many.
    """
    imu = np.asarray(imu, dtype=np.float64)
    if imu.ndim != 2 or imu.shape[1] != 6:
        raise ValueError(f"infer_stream expects (N, 6) IMU samples, got shape {imu.shape}")
    n = len(imu)
    if n == 0:
        return np.zeros((0, 6)), np.zeros((0, 6))
    ctx = net.config.context
    device = next(net.parameters()).device
    n_chunks = math.ceil(n / chunk)
    padded = np.concatenate([np.repeat(imu[:1], ctx, axis=0), imu,
                             np.repeat(imu[-1:], n_chunks * chunk - n, axis=0)])
    starts = np.arange(n_chunks) * chunk  # window start in padded coordinates
    idx = starts[:, None] + np.arange(ctx + chunk)[None, :]
    was_training = net.training
    net.eval()
    sig_out, eta_out = [], []
    src = torch.from_numpy(padded.astype(np.float32))
    for b in range(0, n_chunks, batch):
        win = src[torch.from_numpy(idx[b:b + batch])].to(device)
        s, e = net(win)
        sig_out.append(s[:, ctx:].reshape(-1, 6).cpu().double().numpy())
        eta_out.append(e[:, ctx:].reshape(-1, 6).cpu().double().numpy())
    net.train(was_training)
    return np.concatenate(sig_out)[:n], np.concatenate(eta_out)[:n]


def save_model(net: ImuNet, path: str | os.PathLike, extra: dict | None = None) -> Path:
    """Write weights + the network config (enough to rebuild) atomically, byte-reproducibly."""
    payload = {"format": FORMAT, "config": net.config.model_dump(),
               "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
               "extra": extra or {}}
    buf = io.BytesIO()  # via memory: torch names the archive after the file, and ours is a temp name
    torch.save(payload, buf)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())
    return Path(path)


def load_model(path: str | os.PathLike, device: torch.device | str = "cpu") -> tuple[ImuNet, dict]:
    """Rebuild a network saved by `save_model` -> (net in eval mode, extra dict)."""
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"model {path} does not exist (run the train stage: `dvc repro`)")
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:
        raise ArtifactError(f"model {path} is not a readable torch file: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ArtifactError(f"model {path}: format {got!r}, expected {FORMAT!r}; retrain it")
    net = ImuNet(NetworkParams.model_validate(payload["config"]))
    net.load_state_dict(payload["state_dict"])
    net.to(device).eval()
    return net, payload.get("extra", {})
