"""Collect scripted demonstrations with every sensor rendered, one crash-safe file pair per episode.

Usage:
    python -m egr_ms.collect [--task ID|all] [--episodes 20] [--seed 0] [--out demos/train] [--num-workers 1]
    python -m egr_ms.collect curate --data demos/eval [--out egr_ms/benchmark]

Per task, seeds ``seed, seed+1, ...`` are tried in order until ``--episodes`` of them succeeded: a failed expert
episode is not kept, but its seed is remembered in ``failed.json`` so a re-run neither retries nor forgets it.
Re-running continues where the last run stopped (finished episodes are skipped; a killed run leaves only
temporaries, which are removed). ``--num-workers`` runs episodes in parallel CPU processes (one scene each).
The file format is ``egr_ms.demos.trajectory``'s.

Recovery data (DART, Laskey et al. 2017): with ``--noise-base`` / ``--noise-arm`` the executed action is the
expert's plus Gaussian noise, held for ``--noise-hold`` steps (a chunked policy's errors are correlated over the
steps it executes open-loop), on the base during NAV segments and on the active arm during MAN segments. The
file's ``actions`` are what was executed (so ManiSkill's replay reproduces the episode) and ``expert_actions``
the expert's clean command at every visited state, the label the loader trains on: the demonstrations then show
how to come back from the drift a learned policy makes. The expert is closed-loop, so it corrects the drift itself.

DAgger (``--dagger POLICY``, ``egr_ms.demos.dagger``): the drift is a trained policy's own, not noise. The policy
executes its chunks for ``--dagger-beta``'s complement of the time, the expert labels every visited state.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from egr_ms.demos import trajectory as tj
from egr_ms.demos.dagger import DAgger, PolicyDriver
from egr_ms.demos.noise import NO_NOISE, ActionNoise
from egr_ms.env_options import add_env_option_argument, check_env_options, parse_env_options, recorded_env_options
from egr_ms.fileio import remove_stale_temporaries, write_json
from egr_ms.train.checkpoint import CheckpointError

OBS_MODE = "rgb+segmentation"
CONTROL_MODE = "pd_ee_delta_pos"


class NoiseInjector:
    """Per-episode DART perturbation, deterministic given the episode seed."""

    def __init__(self, noise: ActionNoise, env, seed: int):
        self.noise, self.env = noise, env
        self.gen = torch.Generator().manual_seed(seed * 7919 + 17)
        self.draw = torch.zeros(6)  # the held draw: base (3), arm (3)
        self.t = 0

    def __call__(self, action: torch.Tensor, obs: dict | None = None) -> torch.Tensor:
        from egr_ms import layout
        from egr_ms.envs.task_base import ARMS

        n, env = self.noise, self.env
        if self.t % n.hold == 0:
            self.draw = torch.randn(6, generator=self.gen)
        self.t += 1
        k = int(env.segment[0])
        if k >= len(env.SEGMENTS):
            return action
        out = action.clone()
        if env.SEGMENTS[k].skill == "NAV":
            out[0, layout.BASE] += n.base * self.draw[:3]
        else:
            arm = int(env.segment_arm(k)[0])
            if arm >= 0:
                out[0, layout.ARM_SLICES[ARMS[arm]]] += n.arm * self.draw[3:]
        return out.clamp(-1.0, 1.0)


FRAME_INFO = ("evidence", "gate", "focal_area", "inter_area", "segment")  # per-frame info keys kept (+ contact)


def _numpy_tree(tree: dict) -> dict:
    """A nested dict of batched (1, ...) tensors as a nested dict of unbatched numpy arrays."""
    return {k: _numpy_tree(v) if isinstance(v, dict) else v[0].cpu().numpy() for k, v in tree.items()}


def _stack_frames(frames: list[dict]) -> dict:
    """A list of nested per-frame dicts as one nested dict of (T, ...) arrays."""
    return {k: _stack_frames([f[k] for f in frames]) if isinstance(v, dict) else np.stack([f[k] for f in frames])
            for k, v in frames[0].items()}


class EpisodeRecorder:
    """Accumulates one episode's frames (observation, state, evidence) and actions in ManiSkill's layout."""

    def __init__(self, env):
        self.env, self.obs, self.states, self.info, self.steps = env, [], [], [], []

    def frame(self, obs: dict, info: dict, settling: bool = False) -> None:
        """Record a frame; ``settling`` frames come after the task's success and count to its last segment."""
        sensor_data = {s: {k: v for k, v in d.items() if k in tj.IMAGE_KEYS} for s, d in obs["sensor_data"].items()}
        self.obs.append(_numpy_tree(dict(agent=obs["agent"], extra=obs["extra"], sensor_data=sensor_data)))
        self.states.append(_numpy_tree(self.env.get_state_dict()))
        row = {k: info[k][0].cpu().numpy() for k in FRAME_INFO} | {"contact": info["tactile_contact"][0].cpu().numpy()}
        self.info.append(row)
        if settling:  # the frame before this one has an action now: it belongs to the last segment (the episode's
            # final frame stays past it, where the task is done)
            self.info[-2]["segment"] = np.minimum(self.info[-2]["segment"], len(self.env.SEGMENTS) - 1)

    def step(self, action: torch.Tensor, reward, terminated, truncated, info: dict,
             label: torch.Tensor | None = None) -> None:
        extra = {} if label is None else dict(expert_actions=label[0].cpu().numpy().astype(np.float32))
        self.steps.append(dict(actions=action[0].cpu().numpy().astype(np.float32), **extra,
                               rewards=np.float32(reward[0]), success=info["success"][0].cpu().numpy(),
                               terminated=terminated[0].cpu().numpy(), truncated=truncated[0].cpu().numpy()))

    def arrays(self) -> dict:
        return dict(obs=_stack_frames(self.obs), env_states=_stack_frames(self.states), **_stack_frames(self.steps),
                    **_stack_frames(self.info))

    def segments(self) -> list[dict]:
        """Segment annotations from the per-frame segment index (see ``trajectory``'s docstring)."""
        from egr_ms.envs.task_base import ARMS

        env, seg = self.env, np.array([f["segment"] for f in self.info])
        out = []
        for k, s in enumerate(env.SEGMENTS):
            frames = np.flatnonzero(seg == k)
            arm = int(env.segment_arm(k)[0])
            out.append(dict(index=k, name=s.name, skill=s.skill, start=int(frames[0]), end=int(frames[-1]) + 1,
                            focal_ids=[int(i) for i in env._focal_ids[k, 0] if i >= 0],
                            interaction_ids=[int(i) for i in env._inter_ids[k, 0] if i >= 0],
                            focal=list(s.focal), interaction=list(s.interaction),
                            arm=ARMS[arm] if arm >= 0 else None, relevant_dims=s.relevant_dims, touch=s.touch,
                            budget=s.budget, starts_in_contact=s.starts_in_contact))
        return out


def settle_steps(task_id: str) -> int:
    """Frames a demo of ``task_id`` records after its success (the task class's ``SETTLE_STEPS``)."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    return REGISTERED_ENVS[task_id].cls.SETTLE_STEPS


def env_info(task_id: str, env_options: dict | None = None) -> dict:
    """ManiSkill's ``env_info`` of a trajectory file: its ``env_kwargs`` rebuild the env that recorded it (with our
    env options, ``envs.base_env.ENV_OPTIONS``, so that a replay or a reader sees the controls it ran under)."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    return dict(env_id=task_id, max_episode_steps=REGISTERED_ENVS[task_id].max_episode_steps,
                env_kwargs=dict(obs_mode=OBS_MODE, control_mode=CONTROL_MODE, sim_backend="physx_cpu",
                                **check_env_options(env_options or {})))


def record_episode(env, task_id: str, seed: int, task_dir: Path, noise: ActionNoise = NO_NOISE,
                   dagger: DAgger | None = None, runner=None, weights: str | None = None) -> dict:
    """Run the task's expert for one seed with every sensor rendered; write the episode if it succeeded.
    With an active ``noise`` the executed actions are perturbed and the expert's are kept as labels (DART); with
    ``dagger`` the ``runner`` (a ``PolicyRunner`` of the checkpoint whose weights hash is ``weights``) executes
    some of them instead (DAgger, ``egr_ms.demos.dagger``), and the expert's are kept as labels.

    Returns ``success``, ``frames`` (observations written, 0 on failure) and ``seconds``.
    """
    from egr_ms.demos.experts import expert_class
    from egr_ms.envs import fresh_reset

    t0 = time.perf_counter()
    u = env.unwrapped
    expert = expert_class(task_id)(u)
    rec = EpisodeRecorder(u)
    obs, info = fresh_reset(u, seed)  # the episode must not depend on what this worker ran before
    expert.reset()
    rec.frame(obs, info)
    executor = (PolicyDriver(dagger, runner, u, seed) if dagger is not None
                else NoiseInjector(noise, u, seed) if noise.active else None)
    horizon = env_info(task_id)["max_episode_steps"]
    options = u.env_options
    last = dict(obs=obs)

    def expert_step(settling: bool = False) -> dict:
        label = expert.act()
        action = executor(label, last["obs"]) if executor else label
        last["obs"], reward, terminated, truncated, info = u.step(action)
        rec.step(action, reward, terminated, truncated, info, label=label if executor else None)
        rec.frame(last["obs"], info, settling)
        return info

    while len(rec.steps) < horizon and not bool(info["success"][0]):
        info = expert_step()
    success = bool(info["success"][0])
    settle = settle_steps(task_id) if success else 0
    for _ in range(settle):  # the expert holds on, so the demo shows the stop it ended with (SETTLE_STEPS)
        expert_step(settling=True)
    if success:
        meta = dict(control_mode=CONTROL_MODE, elapsed_steps=len(rec.steps), success=True,
                    instruction=u.instructions[0], language=type(u).language(), segments=rec.segments())
        if settle:
            meta["settle_steps"] = settle
        if noise.active:
            meta["action_noise"] = asdict(noise)
        if dagger is not None:
            meta["dagger"] = dagger.record(weights) | dict(policy_steps=executor.policy_steps)
        tj.write_episode(task_dir, seed, rec.arrays(), meta, env_info(task_id, options))
    return dict(success=success, frames=len(rec.obs) if success else 0, seconds=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------------- workers
_ENVS: dict = {}  # per process: (task id, env options) -> env (built on first use; a worker keeps its scenes)
_RUNNERS: dict = {}  # per process: checkpoint path -> (PolicyRunner, weights hash), for DAgger


def _worker_init() -> None:
    import logging

    import egr_ms.envs  # noqa: F401  (registers the envs in this process)

    torch.set_num_threads(1)  # one simulator per core; torch threads would oversubscribe
    logging.getLogger("mani_skill").setLevel(logging.ERROR)


def _run_job(job: tuple[str, int, str, ActionNoise, dict, DAgger | None]) -> tuple[str, int, dict]:
    import gymnasium as gym

    task_id, seed, out, noise, env_options, dagger = job
    key = (task_id, tuple(sorted(env_options.items())))
    if key not in _ENVS:
        _ENVS[key] = gym.make(task_id, obs_mode=OBS_MODE, control_mode=CONTROL_MODE, **env_options)
    runner, weights = _policy(dagger.policy) if dagger is not None else (None, None)
    return task_id, seed, record_episode(_ENVS[key], task_id, seed, Path(out) / task_id, noise, dagger, runner,
                                         weights)


def _policy(path: str) -> tuple[object, str]:
    """The DAgger policy of this process (loaded once) and its weights hash."""
    if path not in _RUNNERS:
        from egr_ms.policy.runner import PolicyRunner
        from egr_ms.train.base import weights_id
        from egr_ms.train.checkpoint import load_checkpoint

        ckpt = load_checkpoint(path)
        _RUNNERS[path] = (PolicyRunner(ckpt), weights_id(ckpt["model"]))
    return _RUNNERS[path]


# ---------------------------------------------------------------------------------------------------- driver
@dataclass
class TaskProgress:
    """What is on disk for one task: kept episode seeds and failed seeds."""

    task_id: str
    task_dir: Path
    kept: list[int]
    failed: list[int]

    @classmethod
    def scan(cls, out: Path, task_id: str, noise: ActionNoise = NO_NOISE, env_options: dict | None = None,
             dagger: dict | None = None) -> TaskProgress:
        """``dagger``: the driver's record (``DAgger.record``) the folder's episodes must have, None: none."""
        task_dir = out / task_id
        task_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(task_dir)
        kept = tj.list_episodes(task_dir)
        for seed in kept:  # a foreign or corrupt file stops the run here, before anything is added to the folder
            meta = tj.read_meta(tj.episode_paths(task_dir, seed)[1])
            if meta["env_info"]["env_id"] != task_id:
                raise tj.TrajectoryError(f"{task_dir}/traj_{seed}.json is an episode of "
                                         f"{meta['env_info']['env_id']}, not {task_id}")
            settle, want = meta["episodes"][0].get("settle_steps", 0), settle_steps(task_id)
            if settle != want:
                raise tj.TrajectoryError(f"{task_dir}/traj_{seed}.json holds {settle} settle frames after success, "
                                         f"{task_id} now records {want} (SETTLE_STEPS): collect into another --out")
            had_options, want_options = recorded_env_options(meta), env_info(task_id, env_options)["env_kwargs"]
            if any(want_options[k] != v for k, v in had_options.items()):
                raise tj.TrajectoryError(f"{task_dir}/traj_{seed}.json was recorded with env options {had_options}, "
                                         f"this run asks for {env_options or 'the defaults'}: use another --out")
            had = meta["episodes"][0].get("action_noise")
            if had != (asdict(noise) if noise.active else None):
                raise tj.TrajectoryError(f"{task_dir}/traj_{seed}.json was collected with action noise {had}, this "
                                         f"run asks for {asdict(noise) if noise.active else None}: use another --out")
            had = {k: v for k, v in (meta["episodes"][0].get("dagger") or {}).items() if k != "policy_steps"} or None
            if had != dagger:
                raise tj.TrajectoryError(f"{task_dir}/traj_{seed}.json was collected with DAgger {had}, this run "
                                         f"asks for {dagger}: use another --out")
        failed_path = task_dir / "failed.json"
        failed = json.loads(failed_path.read_text())["seeds"] if failed_path.exists() else []
        return cls(task_id, task_dir, kept, sorted(set(failed) - set(kept)))

    def next_seeds(self, first: int, wanted: int, max_attempts: int) -> list[int]:
        """The next untried seeds that could bring the kept count to ``wanted`` (within ``max_attempts``)."""
        tried = set(self.kept) | set(self.failed)
        need = wanted - sum(1 for s in self.kept if first <= s)
        seeds, s = [], first
        while len(seeds) < need and s < first + max_attempts:
            if s not in tried:
                seeds.append(s)
            s += 1
        return seeds

    def record(self, seed: int, success: bool) -> None:
        if success:
            self.kept.append(seed)
        else:
            self.failed.append(seed)
            write_json(self.task_dir / "failed.json", dict(seeds=sorted(self.failed)))


def collect(tasks: list[str], episodes: int, seed: int, out: str | os.PathLike, num_workers: int = 1,
            progress: bool = True, noise: ActionNoise = NO_NOISE, env_options: dict | None = None,
            dagger: DAgger | None = None) -> dict[str, dict]:
    """Collect ``episodes`` successful episodes per task from seeds ``seed, seed+1, ...`` into ``out``, in envs made
    with ``env_options`` (``envs.base_env.ENV_OPTIONS``; recorded in each file's ``env_kwargs``); with ``dagger``, a
    policy drives some of the steps (``egr_ms.demos.dagger``).

    Resumes what is on disk. Returns per task: ``kept`` (episodes on disk in the seed range), ``failed``,
    ``frames`` (of the kept episodes), ``new_frames`` and ``seconds`` (of the episodes run now); and
    ``_wall_seconds`` of the whole call.
    """
    from egr_ms.progress import progress_bar

    out = Path(out)
    max_attempts = 2 * episodes + 10  # a broken expert must not loop forever over seeds
    env_options = dict(env_options or {})
    check_env_options(env_options)  # a bad name or value fails before any worker starts
    if dagger is not None and noise.active:
        raise ValueError("DAgger and DART noise are two ways to leave the expert's path: ask for one of them")
    driver = dagger.record(check_dagger_policy(dagger.policy)) if dagger is not None else None
    progress_by_task = {t: TaskProgress.scan(out, t, noise, env_options, driver) for t in tasks}
    stats = {t: dict(new_frames=0, seconds=0.0) for t in tasks}
    pool = mp.get_context("spawn").Pool(num_workers, initializer=_worker_init) if num_workers > 1 else None
    if pool is None:
        _worker_init()
    t_start = time.perf_counter()
    try:
        total = sum(max(0, episodes - sum(1 for s in p.kept if s >= seed)) for p in progress_by_task.values())
        bar = progress_bar(total=total, desc="collect", unit="ep", disable=not progress)
        while True:
            jobs = [(t, s, str(out), noise, env_options, dagger) for t, p in progress_by_task.items()
                    for s in p.next_seeds(seed, episodes, max_attempts)]
            if not jobs:
                break
            results = pool.imap_unordered(_run_job, jobs) if pool else map(_run_job, jobs)
            for task_id, s, r in results:
                progress_by_task[task_id].record(s, r["success"])
                st = stats[task_id]
                st["new_frames"] += r["frames"]
                st["seconds"] += r["seconds"]
                bar.update(int(r["success"]))
                bar.set_postfix_str(f"{task_id} seed {s}: {'ok' if r['success'] else 'FAILED'}")
        bar.close()
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    wall = time.perf_counter() - t_start
    summary = {}
    for t, p in progress_by_task.items():
        kept = sorted(s for s in p.kept if s >= seed)
        frames = sum(_episode_frames(p.task_dir, s) for s in kept)
        summary[t] = dict(kept=len(kept), failed=len([s for s in p.failed if s >= seed]), frames=frames,
                          new_frames=stats[t]["new_frames"], seconds=stats[t]["seconds"])
    summary["_wall_seconds"] = wall
    return summary


def check_dagger_policy(path: str) -> str:
    """The weights hash of the DAgger policy at ``path``; a clear error where it is no policy of these sensors."""
    from egr_ms import layout
    from egr_ms.train.base import load_base

    ckpt = load_base(path)  # refuses what holds no policy weights
    missing = [s for s in ckpt["policy_config"]["sensors"] if s not in layout.SENSORS]
    if missing:
        raise tj.TrajectoryError(f"the DAgger policy {path} reads sensors {missing} the robot does not have")
    return ckpt["weights_id"]


def _episode_frames(task_dir: Path, seed: int) -> int:
    return int(tj.read_meta(tj.episode_paths(task_dir, seed)[1])["episodes"][0]["elapsed_steps"]) + 1


def print_summary(summary: dict) -> None:
    wall = summary["_wall_seconds"]
    rows = {k: v for k, v in summary.items() if not k.startswith("_")}
    print(f"{'task':<22} {'episodes':>8} {'failed':>6} {'frames':>7} {'new':>6} {'success':>8}")
    for t, r in rows.items():
        tried = r["kept"] + r["failed"]
        print(f"{t:<22} {r['kept']:>8} {r['failed']:>6} {r['frames']:>7} {r['new_frames']:>6} "
              f"{r['kept'] / max(tried, 1):>8.0%}")
    new = sum(r["new_frames"] for r in rows.values())
    print(f"{'total':<22} {sum(r['kept'] for r in rows.values()):>8} {sum(r['failed'] for r in rows.values()):>6} "
          f"{sum(r['frames'] for r in rows.values()):>7} {new:>6}   {new / max(wall, 1e-9):.1f} new frames/s "
          f"over {wall:.0f} s wall")


def main(argv: list[str] | None = None) -> dict:
    import argparse

    import egr_ms.envs

    if argv is None:
        import sys

        argv = sys.argv[1:]
    if argv[:1] == ["curate"]:
        from egr_ms.demos.curate import main as curate_main

        return curate_main(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m egr_ms.collect", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="all", help="a task id or 'all'")
    parser.add_argument("--episodes", type=int, default=20, help="successful episodes wanted per task")
    parser.add_argument("--seed", type=int, default=0, help="first seed (training demos 0.., evaluation 100000..)")
    parser.add_argument("--out", default="demos/train")
    parser.add_argument("--num-workers", type=int, default=1, help="parallel CPU processes")
    parser.add_argument("--noise-base", type=float, default=0.0, help="DART: std of the base command's noise (NAV)")
    parser.add_argument("--noise-arm", type=float, default=0.0, help="DART: std of the active arm's noise (MAN)")
    parser.add_argument("--noise-hold", type=int, default=ActionNoise.hold, help="DART: steps a noise draw is held")
    parser.add_argument("--dagger", metavar="POLICY", default=None,
                        help="DAgger: this checkpoint drives part of each episode, the expert labels it")
    parser.add_argument("--dagger-beta", type=float, default=DAgger.beta,
                        help="DAgger: probability that the expert drives the next --dagger-hold steps")
    parser.add_argument("--dagger-hold", type=int, default=DAgger.hold, help="DAgger: control steps per coin")
    parser.add_argument("--dagger-skills", default=",".join(DAgger.skills),
                        help="DAgger: the segments' skills where the policy may drive (NAV,MAN)")
    add_env_option_argument(parser)
    args = parser.parse_args(argv)
    try:
        tasks = list(egr_ms.envs.TASK_IDS) if args.task == "all" else [egr_ms.envs.check_task_id(args.task)]
    except ValueError as e:
        parser.error(str(e))
    if args.episodes < 1 or args.num_workers < 1:
        parser.error("--episodes and --num-workers must be at least 1")
    try:
        noise = ActionNoise(args.noise_base, args.noise_arm, args.noise_hold)
        env_options = parse_env_options(args.env_option)
        dagger = None if args.dagger is None else DAgger(args.dagger, args.dagger_beta, args.dagger_hold,
                                                         tuple(s for s in args.dagger_skills.split(",") if s))
    except ValueError as e:
        parser.error(str(e))
    try:
        summary = collect(tasks, args.episodes, args.seed, args.out, args.num_workers, noise=noise,
                          env_options=env_options, dagger=dagger)
    except (tj.TrajectoryError, CheckpointError, ValueError) as e:
        parser.exit(2, f"error: {e}\n")
    print_summary(summary)
    return summary
