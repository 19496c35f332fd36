import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Run the model tests on one torch thread: on a shared 2-core machine torch's second worker
    thread spin-waits for a busy core (measured: a ResNet-18 forward 0.13 s on 1 thread, 4.4 s on 2)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
