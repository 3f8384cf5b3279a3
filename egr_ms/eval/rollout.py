"""One Suite 2 trial per reset: a gymnasium env over the benchmark tasks that gymnasium's vector envs can batch.

``TrialEnv`` owns the ManiSkill task envs of one process (made on first use, a few kept), so one worker serves
trials of every task. ``reset(options={"trials": [TrialSpec | None per env]})`` starts the trial meant for this
env's ``index``; ``step`` takes the policy's next ``stride`` actions (stride, 12) and executes them, stopping early
at segment success or at the horizon budget; the observation it returns is the frame the policy sees next. When a
trial ends, ``info["result"]`` holds its metrics as a JSON string (gymnasium batches strings, not nested dicts).
``make_trial_vector`` puts ``n`` of them in a ``SyncVectorEnv`` (one process) or ``AsyncVectorEnv`` (one worker
process per env, ManiSkill's CPU recipe), with autoreset off: the driver resets exactly the envs whose trial ended.
Every task env of a ``TrialEnv`` is made with its distractor set (``envs.distractors``; the set itself travels to
the workers, pickled with their env function, so they need not have registered it).

Metric definitions (recorded per trial):
- ``success``: ``info["segment"] > seg.index`` (the task's own segment-success criterion) after some control step
  within ``seg.budget`` steps; the trial stops at the first success.
- ``ec`` (MAN segments; None for NAV and touch, see ``_Trial``): after some control step, a finger of the active
  arm's gripper (``seg.arm``; on the right arm the tactile pad too) touches the segment's focal actor
  ``SEGMENTS[index].focal[0]`` with a contact force above 1e-3 N (``agent.is_touching``). Frame 0 is not
  checked: a restored snapshot has no contact forces until the first step.
- ``dist`` (m): the minimum over frames 0..T of the distance between the active arm's tool centre and the focal
  actor's origin (MAN, touch; ``dist_to = "focal"``), or between the base's (x, y) and the segment's work place
  ``nav_goal(index)`` (NAV; ``dist_to = "work_place"``).
- ``final_dist`` (m) and ``final_yaw_err`` (rad, absolute, wrapped), NAV only: the base's distance to the work place
  and its heading error on the trial's last frame (at success or at the budget). A NAV segment succeeds within
  ``NAV_POS_TOL`` and ``NAV_YAW_TOL``: these say which of the two a failed trial missed, and by how much.

Every trial starts from a rebuilt scene: ``reset(seed, reconfigure=True)`` then the snapshot. Restoring a snapshot
into a scene that has run other trials leaves PhysX's contact caches of those runs in place, and the same actions
then diverge by millimetres within 20 steps (measured here); a rebuilt scene reproduces a fresh env's rollout
exactly, for 0.2 s per trial. Frames between policy calls are stepped without rendering (``_cameras_off``): the
physics does not depend on it (checked: identical joint trajectories), and a step costs 4.7 ms instead of 11 ms.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import gymnasium as gym
import numpy as np
import torch

from egr_ms import layout
from egr_ms.envs.distractors import DEFAULT, DistractorSet
from egr_ms.envs.room import wrap_angle

DIST_TO = {"NAV": "work_place", "MAN": "focal"}


@dataclass(frozen=True)
class TrialSpec:
    """What one trial needs in a worker process (picklable: the segment is a plain dataclass)."""

    segment: object  # demos.benchmark.BenchmarkSegment
    regime: str
    trial: int
    # the regime's scene hook (regimes.Regime.scene, pickled with the spec to a worker) and its seed, run after the
    # restore: a worker need not know the regime, so one registered in the driver's process runs in every worker
    scene: Callable[[object, int], None] | None = None
    scene_seed: int | None = None


@contextlib.contextmanager
def _cameras_off(env):
    # ManiSkill renders the sensors inside every step() for image obs modes; "none" skips the observation (and with
    # it our evidence hook, unused here). ManiSkill 3.0.1 reads the mode from this attribute on each call.
    mode = env._obs_mode
    env._obs_mode = "none"
    try:
        yield
    finally:
        env._obs_mode = mode


def observation_space(image_sizes: dict[str, tuple[int, int]]) -> gym.spaces.Dict:
    from egr_ms.demos.dataset import STATE_DIM

    spaces = {s: gym.spaces.Box(0, 255, (*image_sizes[s], 3), np.uint8) for s in layout.SENSORS}
    spaces["state"] = gym.spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32)
    return gym.spaces.Dict(spaces)


class _Trial:
    """Running metrics of the trial in progress."""

    def __init__(self, spec: TrialSpec, env):
        seg = spec.segment
        self.spec, self.seg, self.steps, self.success, self.done = spec, seg, 0, False, False
        self.nav = seg.skill == "NAV"
        # EC is None for NAV and for touch segments: a slide keeps the pad on the surface all along, and the feature
        # it looks for (a crack is a slot) is not an object a gripper can touch
        self.ec = None if self.nav or seg.kind == "touch" else False
        self.focal = None if self.nav else getattr(env, env.SEGMENTS[seg.index].focal[0])
        self.goal = env.nav_goal(seg.index)[0].clone() if self.nav else None  # (x, y, yaw)
        self.dist = float("inf")
        self.final_dist = self.final_yaw_err = None
        self.update_dist(env)

    def update_dist(self, env) -> None:
        if self.nav:
            base = env.agent.base_pose[0]
            d = torch.linalg.norm(base[:2] - self.goal[:2])
            self.final_dist, self.final_yaw_err = float(d), float(wrap_angle(base[2] - self.goal[2]).abs())
        else:
            d = torch.linalg.norm(env.agent.tcp[self.seg.arm].pose.p[0] - self.focal.pose.p[0])
        self.dist = min(self.dist, float(d))

    def after_step(self, env) -> None:
        self.steps += 1
        self.update_dist(env)
        if self.ec is False:
            self.ec = bool(env.agent.is_touching(self.seg.arm, self.focal)[0])
        self.success = bool(env.segment[0] > self.seg.index)
        self.done = self.success or self.steps >= self.seg.budget

    def result(self) -> dict:
        out = dict(success=self.success, ec=self.ec, dist=round(self.dist, 6), steps=self.steps,
                   budget=self.seg.budget, dist_to=DIST_TO[self.seg.skill])
        if self.nav:
            out |= dict(final_dist=round(self.final_dist, 6), final_yaw_err=round(self.final_yaw_err, 6))
        return out


class TrialEnv(gym.Env):
    """Benchmark trials in one process; see the module docstring for the reset / step protocol."""

    def __init__(self, index: int, stride: int, image_sizes: dict[str, tuple[int, int]], max_envs: int = 3,
                 distractors: DistractorSet | str = DEFAULT, env_options: dict | None = None):
        self.index, self.stride, self.max_envs = index, stride, max_envs
        self.distractors = distractors  # the task envs' distractor set (envs.distractors.get_distractor_set)
        self.env_options = dict(env_options or {})  # and their options (egr_ms.env_options)
        self.image_sizes = {s: tuple(hw) for s, hw in image_sizes.items()}
        self.observation_space = observation_space(self.image_sizes)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (stride, layout.ACTION_DIM), np.float32)
        self._envs: OrderedDict[str, gym.Env] = OrderedDict()  # task id -> env, least recently used first
        self._trial: _Trial | None = None
        self._obs = {k: np.zeros(sp.shape, sp.dtype) for k, sp in self.observation_space.spaces.items()}  # idle
        self._env = None

    def _task_env(self, task: str):
        # ManiSkill envs take seconds to build: keep the last few tasks' (the driver sorts trials by task).
        if task in self._envs:
            self._envs.move_to_end(task)
        else:
            import egr_ms.envs  # noqa: F401  (registers the tasks in a worker process)

            if len(self._envs) >= self.max_envs:
                self._envs.popitem(last=False)[1].close()
            self._envs[task] = gym.make(task, obs_mode="rgb+segmentation", control_mode="pd_ee_delta_pos",
                                        distractors=self.distractors, **self.env_options)
        return self._envs[task].unwrapped

    def _observe(self, obs: dict) -> dict:
        from egr_ms.demos.dataset import state_vector

        out = {}
        for s in layout.SENSORS:
            img = obs["sensor_data"][s]["rgb"][0].cpu().numpy()
            if img.shape[:2] != self.image_sizes[s]:
                raise ValueError(f"the env renders {s} at {img.shape[:2]}, the evaluation expects "
                                 f"{self.image_sizes[s]}")
            out[s] = img
        out["state"] = state_vector(obs["agent"])[0].numpy().astype(np.float32)
        self._obs = out
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        spec = (options or {}).get("trials", [None] * (self.index + 1))[self.index]
        if spec is None:  # no trial for this env: stay idle
            self._trial = None
            return self._obs, {}
        seg = spec.segment
        u = self._env = self._task_env(seg.task)
        from egr_ms.envs import restore

        restore(u, seg)  # a rebuilt scene (module docstring)
        if spec.scene is not None:
            spec.scene(u, spec.scene_seed)
        self._trial = _Trial(spec, u)
        return self._observe(u.get_obs()), {"instruction": u.instructions[0]}

    def step(self, action):
        t = self._trial
        if t is None or t.done:
            return self._obs, 0.0, False, False, {}
        u = self._env
        acts = torch.as_tensor(np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0))
        with _cameras_off(u):
            for a in acts[: self.stride]:
                u.step(a[None])
                t.after_step(u)
                if t.done:
                    break
        if t.done:
            self._trial = None
            return self._obs, float(t.success), False, False, {"result": json.dumps(t.result())}
        return self._observe(u.get_obs()), 0.0, False, False, {}

    def close(self):
        for env in self._envs.values():
            env.close()
        self._envs.clear()


def _make_trial_env(index: int, stride: int, image_sizes: dict, max_envs: int,
                    distractors: DistractorSet | str = DEFAULT, env_options: dict | None = None) -> TrialEnv:
    torch.set_num_threads(1)  # one simulator per core; torch threads would oversubscribe the CPU
    logging.getLogger("mani_skill").setLevel(logging.ERROR)
    return TrialEnv(index, stride, image_sizes, max_envs, distractors, env_options)


def make_trial_vector(n: int, stride: int, image_sizes: dict, vector: str = "auto", max_envs: int = 3,
                      distractors: DistractorSet | str = DEFAULT, env_options: dict | None = None
                      ) -> gym.vector.VectorEnv:
    """``n`` TrialEnvs: ``vector="sync"`` in this process, ``"async"`` one worker process each (forkserver, as
    ``envs.vector.make_vec_env``), ``"auto"`` async for n > 1. ``distractors``: their envs' distractor set, best
    given as the set itself (a worker process knows only the built-in names)."""
    if vector not in ("auto", "sync", "async"):
        raise ValueError(f"unknown vector mode {vector!r}; choose from auto, sync, async")
    fns = [partial(_make_trial_env, i, stride, dict(image_sizes), max_envs, distractors, env_options)
           for i in range(n)]
    mode = gym.vector.AutoresetMode.DISABLED
    if vector == "sync" or (vector == "auto" and n == 1):
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
    return gym.vector.AsyncVectorEnv(fns, context="forkserver", autoreset_mode=mode)
