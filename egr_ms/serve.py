"""Serve one checkpoint over openpi's websocket policy protocol, as openpi's ``scripts/serve_policy.py`` does.

Usage:
    python -m egr_ms.serve --ckpt runs/quick/train/egr/policy.pt --port 8000 [--host 0.0.0.0]
    python -m egr_ms.eval --ckpt egr=ws://localhost:8000 --regime UsefulOnly      # evaluate it from elsewhere

Any openpi client reaches it too (``openpi_client.websocket_client_policy.WebsocketClientPolicy``). The
observation and response keys are ``egr_ms.wire``'s. ``--port 0`` takes a free port; either way the server prints
``serving NAME on ws://HOST:PORT`` once it listens.

Every observation is predicted in a batch padded to ``eval.policies.MIN_ROWS`` rows, as the in-process evaluation
pads its calls (batch invariance), so a served checkpoint gives the evaluation the same numbers as the checkpoint
loaded in-process, given the same noise (``accepts_noise``).
"""

from __future__ import annotations

import argparse
import logging
import time
import traceback

import numpy as np
import torch

from egr_ms import wire
from egr_ms.demos.dataset import STATE_DIM

log = logging.getLogger(__name__)


class CheckpointPolicy:
    """One of our checkpoints behind openpi's policy interface: ``infer(obs) -> {"actions": (H, 12)}``, ``metadata``."""

    def __init__(self, path: str, device: str = "cpu"):
        from egr_ms.eval.policies import load_policies

        (self.policy,) = load_policies([path], device)  # checked against the benchmark envs' sensors
        runner = self.policy.runner
        self.metadata = dict(protocol=wire.PROTOCOL, name=self.policy.name, ckpt_id=self.policy.ckpt_id,
                             sensors=list(runner.sensors), image_sizes=[list(hw) for hw in runner.cfg.image_sizes],
                             action_horizon=runner.cfg.chunk, action_dim=runner.cfg.action_dim, state_dim=STATE_DIM,
                             accepts_noise=True, train_data=runner.data, train_seed=self.policy.train_seed)

    def infer(self, obs: dict) -> dict:
        """Actions (H, 12) float32 for one observation; a ValueError naming a missing or malformed key."""
        from egr_ms.eval.policies import float_views, predict_rows

        runner = self.policy.runner
        if not isinstance(obs, dict):
            raise ValueError(f"an observation must be a dict, got {type(obs).__name__}")
        images = {s: torch.from_numpy(wire.read_array(obs, wire.image_key(s), (*hw, 3), np.uint8))[None]
                  for s, hw in zip(runner.sensors, runner.cfg.image_sizes, strict=True)}
        state = torch.from_numpy(wire.read_array(obs, wire.STATE_KEY, (STATE_DIM,), np.float32))[None]
        prompt = obs.get(wire.PROMPT_KEY)
        if not isinstance(prompt, str):
            raise ValueError(f"{wire.PROMPT_KEY!r} must be the instruction string, got {type(prompt).__name__}")
        shape = (runner.cfg.chunk, runner.cfg.action_dim)
        noise = (torch.from_numpy(wire.read_array(obs, wire.NOISE_KEY, shape, np.float32))[None]
                 if wire.NOISE_KEY in obs else torch.randn(1, *shape))
        actions = predict_rows(runner, float_views(images, runner.sensors), state, [prompt], noise)
        return {wire.ACTIONS_KEY: actions[0].numpy().astype(np.float32)}


async def _handler(websocket, policy: CheckpointPolicy) -> None:
    """One client: metadata first, then an answer per observation (openpi's ``WebsocketPolicyServer._handler``)."""
    import websockets

    log.info("connection from %s", websocket.remote_address)
    await websocket.send(wire.pack(policy.metadata))
    prev_total = None
    while True:
        try:
            start = time.monotonic()
            obs = wire.unpack(await websocket.recv())
            t = time.monotonic()
            action = policy.infer(obs)
            action["server_timing"] = {"infer_ms": (time.monotonic() - t) * 1000}
            if prev_total is not None:
                action["server_timing"]["prev_total_ms"] = prev_total * 1000
            await websocket.send(wire.pack(action))
            prev_total = time.monotonic() - start
        except websockets.ConnectionClosed:
            log.info("connection from %s closed", websocket.remote_address)
            break
        except Exception:  # the client gets the traceback as text, then the connection closes (openpi's way)
            log.exception("inference failed")
            await websocket.send(traceback.format_exc())
            await websocket.close(code=websockets.frames.CloseCode.INTERNAL_ERROR,
                                  reason="Internal server error. Traceback included in previous frame.")
            break


def _health_check(connection, request):
    import http

    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


async def serve(policy: CheckpointPolicy, host: str, port: int) -> None:
    """Listen until cancelled; prints the address once listening (``port`` 0: a free one)."""
    from websockets.asyncio.server import serve as ws_serve

    async with ws_serve(lambda ws: _handler(ws, policy), host, port, compression=None, max_size=None,
                        process_request=_health_check) as server:
        bound = server.sockets[0].getsockname()[1]
        print(f"serving {policy.metadata['name']} on ws://{host}:{bound}", flush=True)
        await server.serve_forever()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m egr_ms.serve", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", required=True, metavar="[NAME=]PATH", help="a checkpoint (policy.pt)")
    p.add_argument("--port", type=int, default=8000, help="0: a free port (printed)")
    p.add_argument("--host", default="0.0.0.0", help="interface to listen on (0.0.0.0: all)")
    p.add_argument("--threads", type=int, default=1, help="torch threads for the policy")
    return p


def main(argv: list[str] | None = None) -> None:
    import asyncio

    from egr_ms.train.checkpoint import CheckpointError

    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)
    try:
        policy = CheckpointPolicy(args.ckpt)
    except (CheckpointError, ValueError) as e:
        parser.exit(2, f"error: {e}\n")
    try:
        asyncio.run(serve(policy, args.host, args.port))
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
