"""Parallel envs on either backend, with one call.

On ``physx_cuda`` ManiSkill batches ``num_envs`` scenes in one process (GPU simulation and batched
rendering); the CPU backend runs one scene per process, so there the envs are gymnasium's
``AsyncVectorEnv`` over worker processes, each wrapped by ManiSkill's ``CPUGymWrapper``. The observation
layout is the same dict either way, batched along the first axis (torch on CUDA, numpy on the CPU).
"""

from __future__ import annotations

import gymnasium as gym


def _make_cpu_env(env_id: str, kwargs: dict):
    def thunk():
        import torch
        from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

        import egr_ms.envs  # noqa: F401  (registers the envs in the worker process)

        torch.set_num_threads(1)  # one simulator process per core; torch threads would oversubscribe
        return CPUGymWrapper(gym.make(env_id, num_envs=1, sim_backend="physx_cpu", **kwargs))

    return thunk


def make_vec_env(env_id: str, num_envs: int, sim_backend: str = "physx_cpu", context: str = "forkserver",
                 **kwargs) -> gym.Env:
    """``num_envs`` parallel copies of ``env_id``.

    ``sim_backend="physx_cuda"`` returns ManiSkill's own batched env; ``"physx_cpu"`` an ``AsyncVectorEnv`` of
    single-scene workers (``context`` is the multiprocessing start method; forkserver keeps the render
    device out of forked children).
    """
    import egr_ms.envs  # noqa: F401

    if sim_backend in ("physx_cuda", "gpu", "cuda"):
        return gym.make(env_id, num_envs=num_envs, sim_backend="physx_cuda", **kwargs)
    if sim_backend not in ("physx_cpu", "cpu"):
        raise ValueError(f"unknown sim backend {sim_backend!r}; choose from physx_cpu, physx_cuda")
    fns = [_make_cpu_env(env_id, kwargs) for _ in range(num_envs)]
    return gym.vector.AsyncVectorEnv(fns, context=context)
