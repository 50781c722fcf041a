"""The scene's faces for other programs: the gymnasium env (registered here) and the lerobot EnvConfig.

The id is registered by entry-point string, so importing this package (and the EnvConfig) does not load MuJoCo;
``gym.make`` does. ``gym.make`` wraps the env in the ``TimeLimit`` (``max_episode_steps``, the episode's one time
limit) and then :class:`~lerobot_lhi.env.wrappers.EpisodeOutcome`, which names a timeout in ``info["failure"]``."""

import gymnasium as gym

from lerobot_lhi.contract import GYM_ID, MAX_EPISODE_STEPS
from lerobot_lhi.env.wrappers import outcome_wrapper_spec

if GYM_ID not in gym.registry:
    gym.register(
        id=GYM_ID,
        entry_point="lerobot_lhi.env.gym_env:WireInsertionEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
        additional_wrappers=(outcome_wrapper_spec(),),
    )
