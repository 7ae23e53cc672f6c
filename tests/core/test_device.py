"""The device check and the backend set-up, on a CPU (CUDA's answers stubbed where needed)."""

import pytest
import torch

from eventpose.device import backend_flags, configure_backends, torch_device
from eventpose.errors import InputError


def test_a_device_name_torch_does_not_know_or_a_gpu_missing_here_is_an_input_error(monkeypatch):
    assert torch_device("cpu") == torch.device("cpu")
    with pytest.raises(InputError, match="not a torch device"):
        torch_device("gpu0")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(InputError, match="no cuda device here"):
        torch_device("cuda")


def test_a_cuda_index_past_the_gpus_there_are_is_an_input_error_naming_it(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert torch_device("cuda:0") == torch.device("cuda", 0) and torch_device("cuda").index is None
    with pytest.raises(InputError, match=r"no such GPU: 1 here \(cuda:0 .. cuda:0\)") as err:
        torch_device("cuda:5")
    assert "cuda:5" in str(err.value)


@pytest.fixture
def restored_backends(monkeypatch):
    """Whatever a test sets of torch's backends is put back afterwards."""
    monkeypatch.setenv("CUBLAS_WORKSPACE_CONFIG", "")  # recorded, so that the deletion is undone too
    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG")
    saved = (torch.are_deterministic_algorithms_enabled(), torch.backends.cudnn.deterministic,
             torch.backends.cudnn.benchmark, torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32)
    yield
    torch.use_deterministic_algorithms(saved[0])
    (torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark, torch.backends.cudnn.allow_tf32,
     torch.backends.cuda.matmul.allow_tf32) = saved[1:]


def test_a_cuda_device_with_an_index_becomes_the_current_one_and_cudnn_tunes(monkeypatch, restored_backends):
    chosen = []
    monkeypatch.setattr(torch.cuda, "set_device", chosen.append)
    torch.backends.cudnn.benchmark = False
    flags = configure_backends(torch.device("cuda", 3))
    assert chosen == [torch.device("cuda", 3)]  # so pinned memory and new tensors go there, not to GPU 0
    assert flags["cudnn_benchmark"] and not flags["deterministic"]
    configure_backends(torch.device("cpu"))
    assert chosen == [torch.device("cuda", 3)]  # a CPU sets nothing


def test_deterministic_turns_on_deterministic_algorithms_and_off_tf32(monkeypatch, restored_backends):
    import os

    flags = configure_backends(torch.device("cpu"), deterministic=True)
    assert flags == backend_flags() == {"deterministic": True, "cudnn_benchmark": False, "tf32_conv": False,
                                        "tf32_matmul": False}
    assert torch.backends.cudnn.deterministic and os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":4096:8"


def test_free_cores_counts_the_idle_share_of_the_cores(tmp_path, monkeypatch):
    """Half the machine idle over the sample on 2 cores: 1 free core; all of it idle: both; none:
    still 1; an unreadable /proc/stat: the cores this process may use."""
    import os
    import time

    from eventpose.device import free_cores

    stat = tmp_path / "stat"
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)

    def measured(busy: int, idle: int) -> int:
        stat.write_text("cpu  100 0 100 800 0 0 0 0 0 0\n")
        monkeypatch.setattr(time, "sleep", lambda s: stat.write_text(
            f"cpu  {100 + busy} 0 100 {800 + idle} 0 0 0 0 0 0\n"))
        return free_cores(0.0, stat_path=str(stat))

    assert measured(busy=500, idle=500) == 1
    assert measured(busy=0, idle=1000) == 2
    assert measured(busy=1000, idle=0) == 1
    assert free_cores(0.0, stat_path=str(tmp_path / "missing")) == 2
