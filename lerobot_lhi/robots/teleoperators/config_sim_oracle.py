"""``--teleop.type=lhi_sim_oracle``: the scene's scripted oracle as a LeRobot teleoperator (headless operator)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("lhi_sim_oracle")
@dataclass(kw_only=True)
class LHISimOracleConfig(TeleoperatorConfig):
    # id of the lhi_sim_wire robot whose scene it watches (default: the only connected one).
    robot_id: str | None = None
    # Watch mode (LHI): press the intervention button when a failure happens or is imminent, pull back while
    # pressed. False: always drive (manual mode, and DAgger corrections).
    watch: bool = True
    # The human-like variant (reaction lag, jitter, per-episode gains).
    human_like: bool = False
