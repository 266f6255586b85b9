import pytest
import torch

# One intra-op thread: the tests' tensors are small, and with the default (one thread per
# core) a test that shares the CPU with another process spends most of its time waiting on
# the other thread. Measured on this 2-core machine with a training run beside it: the CAT
# "it learns" test took 422 s with 2 threads and about 45 s with 1.
torch.set_num_threads(1)


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)
