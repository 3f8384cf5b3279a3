"""openpi's websocket policy protocol: the wire format, and the observation / response a policy exchanges over it.

No simulator, no torch: ``egr_ms.serve`` (the server) and ``egr_ms.eval.remote`` (the client) both use it.

The protocol, as openpi's ``websocket_client_policy.py`` and ``serving/websocket_policy_server.py`` implement it:

1. The client opens a websocket (no compression, no message size limit). The server first sends its metadata, one
   packed dict.
2. Then, per call, the client sends one observation (a packed dict) and the server answers one packed dict holding
   ``"actions"`` (and ``"server_timing"``). A text frame in place of the answer is the server's error (openpi sends
   its traceback), after which the server closes the connection.
3. An HTTP GET of ``/healthz`` answers 200 OK.

Messages are msgpack with openpi's numpy extension (``openpi_client/msgpack_numpy.py``, itself adapted from
msgpack-numpy without the pickle fallback): an array travels as the map ``{b"__ndarray__": True, b"data": raw
bytes, b"dtype": dtype.str, b"shape": shape}``, a numpy scalar as ``{b"__npgeneric__": True, b"data": value,
b"dtype": dtype.str}``; object, void and complex dtypes are refused.

The observation of one frame (unbatched, keys in openpi's ``observation/...`` style, as its LIBERO example):

- ``"observation/<sensor>"``: uint8 (H, W, 3) for every sensor the policy reads (``head``, ``left_wrist``,
  ``right_wrist`` cameras 64x64, ``tactile`` 32x32: what the benchmark envs render);
- ``"observation/state"``: float32 (33,), the raw proprio state (``demos.dataset.state_vector``);
- ``"prompt"``: str, the task's instruction;
- ``"noise"``: float32 (H, 12), the flow-matching noise, optional: sent only to a server whose metadata says
  ``accepts_noise`` (evaluations then compare methods on the same draws; openpi's servers draw their own).

The response: ``"actions"``, float32 (H, 12) in env units (``egr_ms.layout``'s order), H at least the metadata's
``action_horizon``. The metadata of ``egr_ms.serve``: ``name``, ``ckpt_id``, ``sensors``, ``image_sizes``,
``action_horizon``, ``action_dim``, ``state_dim``, ``accepts_noise``, ``train_data`` and ``protocol``.

>>> msg = unpack(pack({"actions": np.zeros((2, 3), np.float32), "n": np.int64(4)}))
>>> msg["actions"].shape, msg["actions"].dtype, msg["n"]
((2, 3), dtype('float32'), np.int64(4))
"""

from __future__ import annotations

from collections.abc import Mapping

import msgpack
import numpy as np

PROTOCOL = "openpi-websocket-v1"  # what egr_ms.serve's metadata calls the protocol it speaks
STATE_KEY = "observation/state"
PROMPT_KEY = "prompt"
NOISE_KEY = "noise"
ACTIONS_KEY = "actions"


def image_key(sensor: str) -> str:
    """The observation key of a sensor's picture: ``observation/head``, ..."""
    return f"observation/{sensor}"


def _pack_numpy(obj):
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"unsupported dtype on the wire: {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _unpack_numpy(obj):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def pack(obj) -> bytes:
    """One message: msgpack of ``obj`` with numpy arrays and scalars in openpi's encoding."""
    return msgpack.packb(obj, default=_pack_numpy)


def unpack(data: bytes):
    """The inverse of ``pack`` (arrays come back read-only, as views of the message)."""
    return msgpack.unpackb(data, object_hook=_unpack_numpy)


def make_observation(images: Mapping[str, np.ndarray], state: np.ndarray, prompt: str,
                     noise: np.ndarray | None = None) -> dict:
    """The observation dict of one frame: ``images`` {sensor: uint8 (H, W, 3)}, ``state`` (33,), ``prompt``,
    optional ``noise`` (H, 12) (module docstring)."""
    obs = {image_key(s): np.ascontiguousarray(x, dtype=np.uint8) for s, x in images.items()}
    obs[STATE_KEY] = np.ascontiguousarray(state, dtype=np.float32)
    obs[PROMPT_KEY] = str(prompt)
    if noise is not None:
        obs[NOISE_KEY] = np.ascontiguousarray(noise, dtype=np.float32)
    return obs


def read_array(msg: Mapping, key: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """``msg[key]`` as a writable array of ``shape`` and ``dtype``; a ValueError naming the key, the expected and the
    received shape or type otherwise."""
    if key not in msg:
        raise ValueError(f"the message lacks {key!r} (it has {sorted(msg)})")
    x = msg[key]
    if not isinstance(x, np.ndarray):
        raise ValueError(f"{key!r} must be a numpy array of shape {shape}, got {type(x).__name__}")
    if x.shape != tuple(shape) or x.dtype != np.dtype(dtype):
        raise ValueError(f"{key!r} must be {np.dtype(dtype)} {tuple(shape)}, got {x.dtype} {x.shape}")
    return np.array(x)
