"""A policy served over openpi's websocket protocol, evaluated like a checkpoint: ``--ckpt NAME=ws://HOST:PORT``.

``RemoteRunner`` has the part of ``PolicyRunner``'s interface the suites use (``cfg.chunk``, ``cfg.action_dim``,
``sensors``, ``predict``), so Suite 1 and Suite 2 run a policy living in another process, virtualenv or machine
next to ours: one of our checkpoints served by ``python -m egr_ms.serve``, or an openpi policy (pi0, pi0.5) trained
on ``python -m egr_ms.export lerobot`` and served by openpi's ``serve_policy.py``, whose input transforms map
``egr_ms.wire``'s observation keys to the model's.

What the server's metadata may say (``egr_ms.serve`` says all of it): ``action_horizon`` (else the URL must:
``ws://HOST:PORT?horizon=H``), ``sensors`` (default all four), ``image_sizes``, ``name`` (the method name when
``--ckpt`` gives none), ``ckpt_id`` (the records' checkpoint id; default a hash of the URL and the metadata),
``accepts_noise`` (then each call carries the evaluation's flow-matching noise), ``train_data``, ``train_seed``
(records carry it; None when absent).

Differences from in-process evaluation, by construction of the protocol: one observation per call (a batch of B
rows is B round trips; ``min_rows`` = 1, the server pads for batch invariance itself); images travel as uint8, so a
float view is rounded to the uint8 grid first, which is exact for clean and erased views (black is -1.0 = 0) and
quantises blurred or colour-shifted ones (``--operator blur|color``); a server that does not accept the noise
draws its own, so Clean's two passes differ there. Served checkpoints give the in-process records bit for bit
(Suite 2 with ``--num-envs 1``): ``predict_rows`` makes every call's views contiguous and pads it to ``MIN_ROWS``, on
both sides, so a row's actions do not depend on the other rows of its call.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

import numpy as np
import torch

from egr_ms import layout, wire
from egr_ms import sensors as sensor_registry
from egr_ms.policy.model import float_to_uint8
from egr_ms.train.checkpoint import CheckpointError

RECV_TIMEOUT_S = 600.0  # per answer; an openpi server's first call may compile its model for minutes
OPEN_TIMEOUT_S = 30.0


def is_url(path: str) -> bool:
    """A ``--ckpt`` value naming a policy server rather than a file.

    >>> is_url("ws://localhost:8000"), is_url("runs/quick/train/egr/policy.pt")
    (True, False)
    """
    return str(path).startswith(("ws://", "wss://"))


@dataclass(frozen=True)
class RemoteConfig:
    """The policy-config fields the evaluation reads, from the server's metadata."""

    chunk: int  # action horizon H of a prediction
    action_dim: int
    sensors: tuple[str, ...]
    image_sizes: tuple[tuple[int, int], ...]


class RemoteRunner:
    """Inference from a policy server: raw observations in, action chunks (env units) out."""

    min_rows = 1  # eval.policies.predict_rows pads calls to this many rows; the server pads its own batches

    def __init__(self, url: str):
        from websockets.sync.client import connect

        parts = urlsplit(url)
        query = parse_qs(parts.query)
        self.url, uri = url, parts._replace(query="", fragment="").geturl()
        self._stack = contextlib.ExitStack()  # websockets >= 17 wants its connection entered as a context
        try:
            self._ws = self._stack.enter_context(connect(uri, compression=None, max_size=None,
                                                         open_timeout=OPEN_TIMEOUT_S))
            self.metadata = wire.unpack(self._ws.recv(timeout=OPEN_TIMEOUT_S))
        except (OSError, TimeoutError, ValueError) as e:
            raise CheckpointError(f"no policy server at {url} ({type(e).__name__}: {e}); serve a checkpoint with "
                                  "`python -m egr_ms.serve --ckpt PATH --port N`") from None
        except Exception as e:  # websockets' handshake errors (an HTTP server, a closed connection, ...)
            raise CheckpointError(f"{url} does not speak openpi's websocket protocol ({type(e).__name__}: {e})"
                                  ) from None
        if not isinstance(self.metadata, dict):
            raise CheckpointError(f"{url} sent {type(self.metadata).__name__} metadata, expected a dict")
        md = self.metadata
        horizon = md.get("action_horizon", (query.get("horizon") or [None])[0])
        if horizon is None:
            raise CheckpointError(f"{url}: the server's metadata has no action_horizon; give it in the URL, "
                                  f"{url}{'&' if parts.query else '?'}horizon=H")
        sensors = tuple(md.get("sensors", layout.SENSORS))
        unknown = [s for s in sensors if s not in layout.SENSORS]
        if unknown:
            raise CheckpointError(f"{url}: the policy reads sensors {unknown} the benchmark envs do not have "
                                  f"({list(layout.SENSORS)})")
        sizes = md.get("image_sizes", sensor_registry.image_sizes(sensors))  # default: what the envs render
        self.cfg = RemoteConfig(chunk=int(horizon), action_dim=int(md.get("action_dim", layout.ACTION_DIM)),
                                sensors=sensors, image_sizes=tuple(tuple(int(v) for v in hw) for hw in sizes))
        self.method = str(md.get("name", "remote"))
        # what the records need of a training config: the seed, where the server says it
        self.train_config: dict = {} if md.get("train_seed") is None else {"seed": int(md["train_seed"])}
        self.data = md.get("train_data")  # a folder on the server's machine: Suite 1's constants when it is here too
        self.accepts_noise = bool(md.get("accepts_noise", False))
        self.ckpt_id = str(md.get("ckpt_id") or "remote-" + hashlib.sha256(
            json.dumps([url, repr(sorted(md.items()))]).encode()).hexdigest()[:12])

    @property
    def sensors(self) -> tuple[str, ...]:
        return self.cfg.sensors

    def check_sensors(self, sensors: Sequence[str]) -> None:
        """A clear error when the envs lack a sensor the served policy reads."""
        missing = [s for s in self.sensors if s not in sensors]
        if missing:
            raise CheckpointError(f"the served policy reads sensors {list(self.sensors)}; the observations lack "
                                  f"{missing}")

    def infer(self, obs: dict) -> dict:
        """One round trip: an observation dict (``wire.make_observation``) -> the server's answer."""
        self._ws.send(wire.pack(obs))
        answer = self._ws.recv(timeout=RECV_TIMEOUT_S)
        if isinstance(answer, str):  # openpi's servers answer an error with its traceback as text
            raise RuntimeError(f"the policy server at {self.url} failed:\n{answer}")
        return wire.unpack(answer)

    @torch.no_grad()
    def predict(self, images: Mapping[str, torch.Tensor], state: torch.Tensor, instructions: Sequence[str],
                noise: torch.Tensor | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, chunk, A) actions, as ``PolicyRunner.predict``: ``images`` {sensor: uint8 (B, H, W, 3) or float
        (B, 3, H, W) in [-1, 1]}, raw ``state`` (B, 33), ``noise`` (B, chunk, A) sent where the server accepts it."""
        self.check_sensors(list(images))
        pics = {s: uint8_images(images[s]) for s in self.sensors}
        state = state.float().cpu().numpy()
        out = []
        for b in range(state.shape[0]):
            send_noise = noise[b].cpu().numpy() if noise is not None and self.accepts_noise else None
            answer = self.infer(wire.make_observation({s: x[b] for s, x in pics.items()}, state[b], instructions[b],
                                                      send_noise))
            out.append(self._actions(answer))
        return torch.from_numpy(np.stack(out))

    def _actions(self, answer) -> np.ndarray:
        if not isinstance(answer, dict) or wire.ACTIONS_KEY not in answer:
            raise RuntimeError(f"the policy server at {self.url} answered without {wire.ACTIONS_KEY!r}: "
                               f"{sorted(answer) if isinstance(answer, dict) else type(answer).__name__}")
        a = np.asarray(answer[wire.ACTIONS_KEY], dtype=np.float32)
        if a.ndim != 2 or a.shape[0] < self.cfg.chunk or a.shape[1] != self.cfg.action_dim:
            raise RuntimeError(f"the policy server at {self.url} sent actions of shape {a.shape}; expected "
                               f"(>= {self.cfg.chunk}, {self.cfg.action_dim})")
        return a[: self.cfg.chunk]

    def close(self) -> None:
        self._stack.close()


def uint8_images(x: torch.Tensor) -> np.ndarray:
    """(B, H, W, 3) uint8 numpy from uint8 (B, H, W, 3) or float (B, 3, H, W) in [-1, 1] (``policy.float_to_uint8``)."""
    return (x if x.dtype == torch.uint8 else float_to_uint8(x)).cpu().numpy()
