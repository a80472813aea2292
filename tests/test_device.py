"""train.device: auto = cuda when torch sees one, else cpu; validated in params and at use."""

import pytest
import torch

from kiss_imu.config import validate_params
from kiss_imu.errors import InputError, ParamsError
from kiss_imu.model.device import pick_device
from test_config import _minimal


def test_auto_follows_cuda_availability_and_cpu_is_cpu():
    want = "cuda" if torch.cuda.is_available() else "cpu"  # on the default (GPU-less) machine: cpu
    assert pick_device("auto").type == want
    assert pick_device("cpu") == torch.device("cpu")
    assert validate_params(_minimal()).train.device == "auto"


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_a_gpu_is_an_error_naming_the_key():
    with pytest.raises(InputError, match=r"train.device = 'cuda'.*no CUDA device"):
        pick_device("cuda")


def test_unknown_device_is_rejected_naming_the_key():
    with pytest.raises(ParamsError, match=r"train.device = 'tpu': Input should be 'auto', 'cpu' or 'cuda'"):
        validate_params(dict(_minimal(), train={"device": "tpu"}))
    with pytest.raises(InputError, match="train.device = 'gpu'"):
        pick_device("gpu")
