import logging

import pytest


@pytest.fixture(scope="session", autouse=True)
def _quiet_maniskill():
    logging.getLogger("mani_skill").setLevel(logging.ERROR)


@pytest.fixture
def one_thread():
    """Torch on one thread for the test: tiny models only pay thread overhead, and two threads oversubscribe a
    shared 2-core machine."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
