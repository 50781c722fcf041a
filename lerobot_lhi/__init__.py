"""lerobot-lhi: parallax-based imitation learning with human intervention, as a LeRobot plugin.

Importing the package registers, and does nothing else:
- the gymnasium id ``lerobot_lhi/WireInsertion-v0``;
- ``--env.type=wire_insertion`` for lerobot-eval;
- ``--policy.type=lhi`` for lerobot-train / lerobot-eval.
"""

__version__ = "0.1.0"
from lerobot_lhi.policy import configuration_lhi  # noqa: F401
from lerobot_lhi.env import lerobot_env  # noqa: F401  (gym id + --env.type=wire_insertion)
