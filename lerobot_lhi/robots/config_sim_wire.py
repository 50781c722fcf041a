"""``--robot.type=lhi_sim_wire``: the bundled MuJoCo scene as a LeRobot robot (no hardware needed)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.robots.config import RobotConfig


@RobotConfig.register_subclass("lhi_sim_wire")
@dataclass(kw_only=True)
class LHISimWireConfig(RobotConfig):
    # Policy/dataset image resolution per eye (rendered at render_size, area-downsampled).
    image_size: int = 128
    render_size: int = 128
    # lab | room (the env's conditions, see --env.condition of lerobot-lhi record).
    condition: str = "lab"
    # curtain | sunny | cloudy | night | mixed; unset: the condition's own.
    lighting: str | None = None
    # Also observe the no-wire reference images (left_ref, right_ref).
    reference_images: bool = True
    # Start at p_home + p_noise (Algorithms 1-2); false: at p_home exactly (Algorithm 3).
    start_noise: bool = True
    # Seed of the first episode; each new episode uses the next seed.
    seed: int = 0
    # Control steps before an episode times out.
    max_episode_steps: int = 200
    # Start the next episode by itself when one ends (lerobot-rollout / lerobot-record run without resets).
    auto_reset: bool = True
