"""lerobot-lhi: parallax-based imitation learning with human intervention, as a LeRobot plugin.

Importing the package registers, and does nothing else:
- the gymnasium id ``lerobot_lhi/WireInsertion-v0``;
- ``--env.type=wire_insertion`` for lerobot-eval;
- ``--policy.type=lhi`` for lerobot-train / lerobot-eval;
- ``--robot.type=lhi_sim_wire`` / ``lhi_xarm6``, ``--teleop.type=lhi_sim_oracle`` / ``geomagic_touch``, camera
  ``zed_mini`` (``lerobot_lhi.robots``; hardware SDKs are imported only when a device connects).
"""

__version__ = "0.1.0"
from lerobot_lhi.policy import configuration_lhi  # noqa: F401
from lerobot_lhi.env import lerobot_env  # noqa: F401  (gym id + --env.type=wire_insertion)
from lerobot_lhi import robots  # noqa: F401, E402  (robots, teleoperators, cameras)
