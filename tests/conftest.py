import json
import logging
import os

import pytest

# Two 3-frame PressButton release segments of the shipped benchmark, with 40-step Suite 2 budgets
PRESS = ["EGR-PressButton-v0_s100000_k2", "EGR-PressButton-v0_s100001_k2"]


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


@pytest.fixture(scope="module")
def press_bench(tmp_path_factory):
    """A benchmark folder holding only the two PressButton release segments ``PRESS`` (the shipped snapshots)."""
    from egr_ms.demos.benchmark import PACKAGE_DIR

    out = tmp_path_factory.mktemp("bench")
    data = json.loads((PACKAGE_DIR / "benchmark.json").read_text())
    data["segments"] = [s for s in data["segments"] if s["id"] in PRESS]
    (out / "benchmark.json").write_text(json.dumps(data))
    os.symlink(PACKAGE_DIR / "snapshots.h5", out / "snapshots.h5")
    return out
