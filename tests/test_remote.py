"""Remote policies over openpi's websocket protocol: the wire format is openpi's byte for byte, openpi's own client
talks to ``egr_ms.serve``, and a checkpoint served from a subprocess gives the evaluation the records it gives
in-process (Suite 1 and Suite 2, bit-exact)."""

import json
import os
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from egr_ms import layout, wire
from egr_ms.demos.benchmark import PACKAGE_DIR
from egr_ms.eval import cli
from egr_ms.eval.policies import ENV_IMAGE_SIZES, float_views, load_policies, predict_rows, untrained_checkpoint
from egr_ms.eval.results import read_jsonl
from egr_ms.policy.config import PolicyConfig

TINY = PolicyConfig(chunk=8, width=32, expert_width=16, depth=2, n_heads=2, head_dim=16, stem_channels=8)
PRESS = "EGR-PressButton-v0_s100000_k2"  # a 3-frame segment with a 40-step budget

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """(checkpoint path, ws:// URL): an untrained, perturbed checkpoint served by ``egr_ms.serve`` in a subprocess."""
    root = tmp_path_factory.mktemp("served")
    data = json.loads((PACKAGE_DIR / "benchmark.json").read_text())
    ckpt = untrained_checkpoint(root / "policy.pt", sorted({s["instruction"] for s in data["segments"]}),
                                method="egr", policy_config=TINY, perturb=0.05)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    with open(root / "serve.log", "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "egr_ms.serve", "--ckpt", str(ckpt), "--port", "0",
                                 "--host", "127.0.0.1"], stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    try:
        line = proc.stdout.readline()  # "serving egr on ws://127.0.0.1:PORT" once it listens
        assert line.startswith("serving egr on ws://"), f"{line!r}; log: {(root / 'serve.log').read_text()}"
        yield ckpt, line.split()[-1]
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.fixture(scope="module")
def press_bench(benchmark_of):
    """A benchmark folder holding one PressButton segment of the shipped benchmark."""
    return benchmark_of([PRESS])  # conftest.py


def _observation(seed: int = 0) -> tuple[dict, np.ndarray]:
    rng = np.random.default_rng(seed)
    images = {s: rng.integers(0, 256, (*ENV_IMAGE_SIZES[s], 3), dtype=np.uint8) for s in layout.SENSORS}
    noise = rng.normal(size=(TINY.chunk, layout.ACTION_DIM)).astype(np.float32)
    return wire.make_observation(images, rng.normal(size=33), "press the button", noise), noise


def test_wire_format_is_openpis_byte_for_byte():
    mp = pytest.importorskip("openpi_client.msgpack_numpy")
    obs, _ = _observation()
    msg = {**obs, "nested": {"mask": np.array([True, False]), "n": np.int64(3), "f": np.float32(0.5)}, "list": [1, "a"]}
    assert wire.pack(msg) == mp.packb(msg)
    for back in (wire.unpack(mp.packb(msg)), mp.unpackb(wire.pack(msg))):
        assert back.keys() == msg.keys() and back["prompt"] == "press the button" and back["list"] == [1, "a"]
        for k in obs:
            if k != "prompt":
                assert back[k].dtype == obs[k].dtype and np.array_equal(back[k], obs[k])
        assert back["nested"]["n"] == 3 and back["nested"]["n"].dtype == np.int64
    for pack in (wire.pack, mp.packb):
        with pytest.raises(ValueError, match="dtype"):
            pack({"x": np.array([object()])})


@pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager:DeprecationWarning")
def test_openpi_client_talks_to_the_served_checkpoint(served):
    client_mod = pytest.importorskip("openpi_client.websocket_client_policy")
    ckpt, url = served
    client = client_mod.WebsocketClientPolicy(url)
    meta = client.get_server_metadata()
    assert meta["action_horizon"] == TINY.chunk and meta["sensors"] == list(layout.SENSORS) and meta["accepts_noise"]
    obs, noise = _observation(1)
    actions = client.infer(obs)["actions"]
    (local,) = load_policies([str(ckpt)])
    images = {s: torch.from_numpy(obs[wire.image_key(s)])[None] for s in layout.SENSORS}
    expected = predict_rows(local.runner, float_views(images, layout.SENSORS),
                            torch.from_numpy(obs[wire.STATE_KEY])[None], [obs["prompt"]], torch.from_numpy(noise)[None])
    assert actions.shape == (TINY.chunk, layout.ACTION_DIM) and np.array_equal(actions, expected[0].numpy())
    with pytest.raises(RuntimeError, match="lacks 'observation/head'"):  # openpi's client raises the server's text
        client.infer({"prompt": "press the button"})
    health = url.replace("ws://", "http://") + "/healthz"
    assert urllib.request.urlopen(health, timeout=10).read() == b"OK\n"


def test_served_checkpoint_gives_the_in_process_records(served, press_bench, tmp_path):
    ckpt, url = served
    common = ["--benchmark", str(press_bench), "--regime", "all", "--trials", "1", "--num-envs", "1",
              "--vector", "sync", "--no-report", "--quiet"]
    here = cli.main(["--ckpt", f"egr={ckpt}", "--out", str(tmp_path / "here"), *common])
    there = cli.main(["--ckpt", f"egr={url}", "--out", str(tmp_path / "there"), *common])
    assert here["suite1_written"] == there["suite1_written"] == 3  # Clean, NoUseless, UsefulOnly
    assert here["suite2_written"] == there["suite2_written"] == 3
    s2_here, s2_there = _by_trial(tmp_path / "here" / "suite2.jsonl"), _by_trial(tmp_path / "there" / "suite2.jsonl")
    assert s2_here.keys() == s2_there.keys() and {r["ckpt"] for r in s2_there.values()} == {url}
    for key, r in s2_here.items():  # bit-exact: every call of one env is one row here as there (see below)
        assert _without_ckpt(r) == _without_ckpt(s2_there[key])
    # Suite 1 passes a segment's frames in one batch here and one row per call there: predict_rows gives every
    # call one memory layout and pads it to MIN_ROWS, so the records are bit-exact too
    s1_here, s1_there = _by_trial(tmp_path / "here" / "suite1.jsonl"), _by_trial(tmp_path / "there" / "suite1.jsonl")
    assert s1_here.keys() == s1_there.keys()
    for key, r in s1_here.items():
        assert _without_ckpt(r) == _without_ckpt(s1_there[key])
    by = {r["regime"]: r for r in read_jsonl(tmp_path / "there" / "suite1.jsonl")}
    assert by["Clean"]["mse_corrupt"] == by["Clean"]["mse_full"] > 0  # the noise travelled with each call
    assert by["UsefulOnly"]["mse_corrupt"] != by["UsefulOnly"]["mse_full"]


def _without_ckpt(record: dict) -> dict:
    return {k: v for k, v in record.items() if k != "ckpt"}


def _by_trial(path) -> dict:
    return {(r["segment"], r["regime"], r.get("trial")): r for r in read_jsonl(path)}


def test_no_server_is_a_clear_error(press_bench, tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["--ckpt", "egr=ws://127.0.0.1:1", "--benchmark", str(press_bench), "--out", str(tmp_path)])
    assert "no policy server at ws://127.0.0.1:1" in capsys.readouterr().err
