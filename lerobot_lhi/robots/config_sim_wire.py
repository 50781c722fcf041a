"""``--robot.type=lhi_sim_wire``: the bundled MuJoCo scene as a LeRobot robot (no hardware needed)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.robots.config import RobotConfig

from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig


@RobotConfig.register_subclass("lhi_sim_wire")
@dataclass(kw_only=True)
class LHISimWireConfig(RobotConfig):
    # The scene, exactly as lerobot-eval's --env.type=wire_insertion builds it (--robot.env.image_size=...,
    # --robot.env.reference_images=..., --robot.env.episode_length=..., --robot.env.lighting=...).
    env: WireInsertionEnvConfig = field(default_factory=WireInsertionEnvConfig)
    # Seed of the first episode; each new episode uses the next seed.
    seed: int = 0
    # Start the next episode by itself when one ends (lerobot-rollout / lerobot-teleoperate run without resets;
    # under lerobot-record each recorded episode starts a fresh one instead: docs/SIM_ROBOT.md).
    auto_reset: bool = True
