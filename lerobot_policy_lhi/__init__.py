"""Discovery shim: LeRobot imports the module named like the distribution (``lerobot_policy_lhi``).

Importing it registers everything ``lerobot_lhi`` provides: ``--policy.type=lhi``, ``--env.type=wire_insertion``
and the gymnasium id.
"""

import lerobot_lhi  # noqa: F401  (registrations happen on import)
