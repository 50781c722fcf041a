"""lerobot-lhi: parallax-based imitation learning with human intervention, as a LeRobot plugin.

Importing the package does nothing else: each layer loads only its own dependencies (the scene needs MuJoCo but
not LeRobot, the policy LeRobot but not MuJoCo). LeRobot's plugin discovery imports ``lerobot_policy_lhi``, which
registers the policy, the env, the robots, teleoperators and cameras, and the gymnasium id.
"""

__version__ = "0.1.0"
