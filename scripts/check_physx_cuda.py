"""Check the GPU path: N parallel envs on physx_cuda with every sensor, batched rendering, steps/s.

Usage (on a machine with an NVIDIA GPU and a Vulkan driver):
    python scripts/check_physx_cuda.py --num-envs 64 --steps 100

Prints the observation shapes of every sensor, the tactile contact signal's shape, whether the right arm's
EE controller moved every env's gripper (GPU IK via pytorch_kinematics), and env-steps per second.
Exit code 0 when every check passed.
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import torch

import egr_ms.envs  # noqa: F401
from egr_ms import layout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="EGR-SensorCheck-v0")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args(argv)
    if not torch.cuda.is_available():
        print("no CUDA device: this script checks the physx_cuda path only")
        return 2
    t0 = time.perf_counter()
    env = gym.make(args.env_id, num_envs=args.num_envs, sim_backend="physx_cuda", obs_mode="rgb+segmentation")
    obs, _ = env.reset(seed=0)
    print(f"built {args.num_envs} envs in {time.perf_counter() - t0:.1f} s on {torch.cuda.get_device_name()}")
    ok = True
    for name in layout.SENSORS:
        shapes = {k: tuple(v.shape) for k, v in obs["sensor_data"][name].items()}
        good = all(s[0] == args.num_envs for s in shapes.values())
        ok &= good
        print(f"  {name:12s} {shapes} {'ok' if good else 'WRONG BATCH'}")
    print("  tactile_contact", tuple(obs["extra"]["tactile_contact"].shape))

    agent = env.unwrapped.agent
    p0 = agent.tcp_pose_in_base("right")[:, :3].clone()
    action = torch.zeros(args.num_envs, layout.ACTION_DIM, device=env.unwrapped.device)
    action[:, layout.RIGHT_ARM] = torch.tensor([1.0, 0.0, 0.0])
    for _ in range(3):
        env.step(action)
    moved = (agent.tcp_pose_in_base("right")[:, 0] - p0[:, 0])
    good = bool((moved > 0.02).all())
    ok &= good
    print(f"  right EE +x over 3 steps: min {moved.min():.3f} m, max {moved.max():.3f} m {'ok' if good else 'FAILED'}")

    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        env.step(torch.rand(args.num_envs, layout.ACTION_DIM, device=env.unwrapped.device) * 2 - 1)
    torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    print(f"steps/s {args.steps / dt:.1f}, env-steps/s {args.num_envs * args.steps / dt:.0f} "
          f"({args.num_envs} envs, 4 sensors, rgb+segmentation)")
    env.close()
    print("ALL OK" if ok else "SOME CHECKS FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
