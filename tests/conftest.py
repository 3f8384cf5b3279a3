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


@pytest.fixture(scope="session")
def benchmark_of(tmp_path_factory):
    """``benchmark_of(ids)``: a benchmark folder holding only those segments of the shipped benchmark (its
    snapshots file linked, not copied)."""
    from egr_ms.demos.benchmark import PACKAGE_DIR

    def make(ids):
        out = tmp_path_factory.mktemp("bench")
        data = json.loads((PACKAGE_DIR / "benchmark.json").read_text())
        data["segments"] = [s for s in data["segments"] if s["id"] in ids]
        assert {s["id"] for s in data["segments"]} == set(ids), f"segments {ids} are not all in the benchmark"
        (out / "benchmark.json").write_text(json.dumps(data))
        os.symlink(PACKAGE_DIR / "snapshots.h5", out / "snapshots.h5")
        return out

    return make


@pytest.fixture(scope="module")
def press_bench(benchmark_of):
    """A benchmark folder holding only the two PressButton release segments ``PRESS`` (the shipped snapshots)."""
    return benchmark_of(PRESS)
