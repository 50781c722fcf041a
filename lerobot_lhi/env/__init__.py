"""The scene's faces for other programs: the gymnasium env (registered here) and the lerobot EnvConfig."""

import gymnasium as gym

from lerobot_lhi.env.gym_env import MAX_EPISODE_STEPS

GYM_ID = "lerobot_lhi/WireInsertion-v0"

if GYM_ID not in gym.registry:
    gym.register(id=GYM_ID, entry_point="lerobot_lhi.env.gym_env:WireInsertionEnv", max_episode_steps=MAX_EPISODE_STEPS)
