"""ManiSkill's trajectory replay tool on egr-ms demonstrations: ``mani_skill.trajectory.replay_trajectory`` with the
egr-ms envs registered, same arguments (``--help``).

Usage:
    # replay by env states: every frame restored, the episode's success checked
    python -m egr_ms.replay --traj-path demos/train/EGR-PushBlock-v0/traj_0.h5 --use-env-states -b physx_cpu
    # re-render in another obs mode and save it (traj_0.rgb.pd_ee_delta_pos.physx_cpu.h5) and a video (0.mp4),
    # both written beside the input file
    python -m egr_ms.replay --traj-path demos/train/EGR-PushBlock-v0/traj_0.h5 --use-env-states -b physx_cpu \\
        -o rgb --save-traj --save-video

Why a wrapper and not ``python -m mani_skill.trajectory.replay_trajectory`` itself: the tool makes the env with
``gym.make(env_id)``, the id from the trajectory's JSON, and neither gymnasium 1.x nor ManiSkill 3.0 loads env
plugins, so an env registered outside ManiSkill exists only in a process that imported its package. The other
ways in (an ``egr_ms.envs:EGR-...`` id in every JSON, or a ``.pth`` file importing the simulator into every Python
process) would change the demo files or every process; this module only imports ``egr_ms.envs`` first. ManiSkill's
workers (``-n`` > 1) are spawned processes, which import this module as their main module and so register the
envs too.
"""

from __future__ import annotations

import multiprocessing as mp
import sys

import egr_ms.envs  # noqa: F401  (registers the envs, here and in the tool's spawned workers)


def main(argv: list[str] | None = None) -> None:
    from mani_skill.trajectory import replay_trajectory

    replay_trajectory.main(replay_trajectory.parse_args(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    mp.set_start_method("spawn")  # as ManiSkill's script: its workers must not fork a simulator
    main()
