"""``--env.type=wire_insertion`` for lerobot-eval / lerobot-train's in-training eval.

The features map the env's observation keys to LeRobot's names: ``pixels/<cam>`` -> ``observation.images.<cam>``
(left, right, and left_ref, right_ref when ``reference_images``), ``agent_pos`` -> ``observation.state``. Each env is
``gym.make``'s (the ``TimeLimit`` at ``episode_length``, then ``EpisodeOutcome``, which appends every finished
episode to ``outcome_log`` when set).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import gymnasium as gym
from gymnasium.vector import AutoresetMode
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_lhi.contract import CAMERAS, CONTROL_HZ, GYM_PACKAGE, GYM_TASK, MAX_EPISODE_STEPS, REF_CAMERAS
from lerobot_lhi.env.wrappers import outcome_wrapper_spec, step_log_wrapper_spec
from lerobot_lhi.errors import in_range, one_of


@EnvConfig.register_subclass("wire_insertion")
@dataclass
class WireInsertionEnvConfig(EnvConfig):
    task: str | None = GYM_TASK
    fps: int = CONTROL_HZ
    episode_length: int = MAX_EPISODE_STEPS
    image_size: int = 128
    render_size: int = 128
    # lab (§4.3-4.5: curtains, wire attached by hand) | room (§4.6: no curtains, automatic picking: more posture noise)
    condition: str = "lab"
    # curtain | sunny | cloudy | night | mixed (= one of sunny / cloudy / night per episode); empty: the condition's
    # (lab: curtain, room: mixed)
    lighting: str | None = None
    # also observe the no-wire reference images L^-1, R^-1 (paper §4.6)
    reference_images: bool = True
    # start at p_home + p_noise (Algorithms 1-2); false: at p_home exactly, as in Algorithm 3's autonomous runs
    start_noise: bool = True
    render_mode: str = "rgb_array"
    # one perturbation factor (camera_pose | lighting | distractors | appearance | image_corruption; empty: none) at
    # perturbation_level 0 (nominal) .. 3 (1 when a factor is named alone): lerobot_lhi/scene/perturbations.py
    perturbation: str | None = None
    perturbation_level: int | None = None
    # factors drawn per episode at training ranges (levels 0 .. 2), comma-separated, e.g. camera_pose,lighting: for
    # demonstrations that train robustness (lerobot-rollout's recordings), never for an evaluation
    randomize: str | None = None
    # append one JSON line per finished episode (seed, success, failure reason, pull-backs, steps) to this file
    outcome_log: str | None = None
    # append one JSON line per state (reset and every step: action, gripper, wire tip in the block frame) to this file
    step_log: str | None = None
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        from lerobot_lhi.scene import perturbations
        from lerobot_lhi.scene.world import CONDITION_CHOICES, LIGHTING_CHOICES

        # checked here, where lerobot-eval parses its flags, not at the env's construction inside its vector env
        one_of("--env.condition", self.condition, CONDITION_CHOICES)
        if self.lighting:
            one_of("--env.lighting", self.lighting, LIGHTING_CHOICES)
        in_range("--env.render_size", self.render_size, 1, integer=True)
        in_range(
            "--env.image_size",
            self.image_size,
            1,
            self.render_size,
            integer=True,
            fix=f"images are area-downsampled from --env.render_size={self.render_size}"
            if isinstance(self.image_size, int) and self.image_size > self.render_size
            else None,
        )
        in_range("--env.episode_length", self.episode_length, 1, integer=True)
        self.perturbation = self.perturbation or None
        self.perturbation_level = perturbations.check(
            self.perturbation, self.perturbation_level, "--env.perturbation", "--env.perturbation_level"
        )
        self.randomize = ",".join(perturbations.check_randomize(self.randomize, "--env.randomize")) or None
        cams = CAMERAS + (REF_CAMERAS if self.reference_images else ())
        img = PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3))
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(3,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(3,)),
            **{f"pixels/{c}": img for c in cams},
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            **{f"pixels/{c}": f"{OBS_IMAGES}.{c}" for c in cams},
        }

    @property
    def package_name(self) -> str:
        return GYM_PACKAGE

    @property
    def gym_kwargs(self) -> dict:
        return {
            "max_episode_steps": self.episode_length,
            "image_size": self.image_size,
            "render_size": self.render_size,
            "condition": self.condition,
            "lighting": self.lighting,
            "reference_images": self.reference_images,
            "start_noise": self.start_noise,
            "render_mode": self.render_mode,
            "perturbation": self.perturbation,
            "perturbation_level": self.perturbation_level,
            "randomize": self.randomize,
        }

    def make_env(self):
        """One env of this config: ``gym.make``'s, its ``EpisodeOutcome`` logging to ``outcome_log`` (and a
        ``StepLog`` to ``step_log`` when set)."""
        logged = (outcome_wrapper_spec(self.outcome_log),)
        if self.step_log:
            logged += (step_log_wrapper_spec(self.step_log),)
        spec = dataclasses.replace(gym.spec(self.gym_id), additional_wrappers=logged)
        return gym.make(spec, disable_env_checker=self.disable_env_checker, **self.gym_kwargs)

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict:
        """LeRobot's single-task default (``EnvConfig.create_envs``), each env from :meth:`make_env`."""
        vec_cls, extra = gym.vector.SyncVectorEnv, {}
        if use_async_envs and n_envs > 1:
            vec_cls, extra = gym.vector.AsyncVectorEnv, {"context": "forkserver"}
        return {
            self.type: {0: vec_cls([self.make_env] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP, **extra)}
        }
