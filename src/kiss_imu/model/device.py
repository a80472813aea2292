"""`train.device` -> a torch device, for training and for the evaluate stage's network inference."""

from __future__ import annotations

import torch

from kiss_imu.errors import InputError


def pick_device(setting: str) -> torch.device:
    """auto = cuda when torch sees one, else cpu; cuda without one is an error, not a silent fallback."""
    if setting not in ("auto", "cpu", "cuda"):
        raise InputError(f"train.device = {setting!r}: expected one of ['auto', 'cpu', 'cuda']")
    if setting == "cuda" and not torch.cuda.is_available():
        raise InputError("train.device = 'cuda' but no CUDA device is available; use 'auto' or 'cpu'")
    if setting == "cpu" or (setting == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    return torch.device("cuda")
