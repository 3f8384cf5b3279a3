"""CPU parallel envs: gymnasium's AsyncVectorEnv over single-scene ManiSkill workers."""

import numpy as np

from egr_ms import layout
from egr_ms.envs.vector import make_vec_env


def test_async_vector_env_steps_two_workers():
    env = make_vec_env("EGR-SensorCheck-v0", 2)
    try:
        obs, _ = env.reset(seed=[0, 1])
        assert obs["sensor_data"]["head"]["rgb"].shape == (2, 64, 64, 3)
        assert obs["sensor_data"][layout.TACTILE]["rgb"].shape == (2, 32, 32, 3)
        # different seeds, different cube placements, different pictures
        assert not np.array_equal(obs["sensor_data"]["head"]["rgb"][0], obs["sensor_data"]["head"]["rgb"][1])
        action = np.zeros((2, layout.ACTION_DIM), np.float32)
        action[0, layout.BASE] = [1.0, 0.0, 0.0]
        for _ in range(5):
            obs, reward, terminated, truncated, info = env.step(action)
        base = obs["agent"]["base_pose"]
        assert base[0, 0] > 0.05 and abs(base[1, 0]) < 1e-3
        assert obs["extra"]["tactile_contact"].shape == (2,)
    finally:
        env.close()
