"""``--env.type=wire_insertion`` for lerobot-eval / lerobot-train's in-training eval.

The features map the env's observation keys to LeRobot's names: ``pixels/<cam>`` -> ``observation.images.<cam>``
(left, right, and left_ref, right_ref when ``reference_images``), ``agent_pos`` -> ``observation.state``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_lhi.contract import CAMERAS, CONTROL_HZ, GYM_PACKAGE, GYM_TASK, MAX_EPISODE_STEPS, REF_CAMERAS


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
    # append one JSON line per finished episode (success, failure reason, pull-backs) to this file
    outcome_log: str | None = None
    # append one JSON line per state (reset and every step: action, gripper, wire tip in the block frame) to this file
    step_log: str | None = None
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        cams = CAMERAS + (REF_CAMERAS if self.reference_images else ())
        img = PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3))
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(3,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(3,)),
            **{f"pixels/{c}": img for c in cams},
        }
        self.features_map = {ACTION: ACTION, "agent_pos": OBS_STATE, **{f"pixels/{c}": f"{OBS_IMAGES}.{c}" for c in cams}}

    @property
    def package_name(self) -> str:
        return GYM_PACKAGE

    @property
    def gym_kwargs(self) -> dict:
        return {
            "max_episode_steps": self.episode_length,
            "timeout_steps": self.episode_length,
            "image_size": self.image_size,
            "render_size": self.render_size,
            "condition": self.condition,
            "lighting": self.lighting,
            "reference_images": self.reference_images,
            "start_noise": self.start_noise,
            "render_mode": self.render_mode,
            "outcome_log": self.outcome_log,
            "step_log": self.step_log,
        }
