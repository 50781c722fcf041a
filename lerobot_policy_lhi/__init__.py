"""What LeRobot's plugin discovery imports: ``register_third_party_plugins()`` (run by lerobot-train, lerobot-eval
and every ``lerobot-*`` script) imports each installed distribution named ``lerobot_policy_*`` as a module.

Importing it registers ``--policy.type=lhi`` and, where MuJoCo is installed, ``--env.type=wire_insertion`` and the
gymnasium id ``lerobot_lhi/WireInsertion-v0``. The policy comes first and needs no MuJoCo, so a training box or
a robot computer without it still trains and runs the policy.
"""

import logging

from lerobot_lhi.policy import configuration_lhi  # noqa: F401  (--policy.type=lhi)

try:
    from lerobot_lhi.env import lerobot_env  # noqa: F401  (--env.type=wire_insertion and the gym id)
except ModuleNotFoundError as e:
    if e.name != "mujoco":
        raise
    logging.getLogger(__name__).info("MuJoCo is not installed: --env.type=wire_insertion is not available")
