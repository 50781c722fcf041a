"""What LeRobot's plugin discovery imports: ``register_third_party_plugins()`` (run by lerobot-train, lerobot-eval
and every ``lerobot-*`` script) imports each installed distribution named ``lerobot_policy_*`` as a module.

Importing it registers everything this plugin adds to LeRobot: ``--policy.type=lhi``; the hardware
``--robot.type=lhi_xarm6``, ``--teleop.type=geomagic_touch`` and camera ``zed_mini`` (their SDKs load only when a
device connects); the scene's oracle as ``--teleop.type=lhi_sim_oracle``; and the bundled scene:
``--env.type=wire_insertion``, the gymnasium id ``lerobot_lhi/WireInsertion-v0`` and ``--robot.type=lhi_sim_wire``.
None of it loads MuJoCo (the scene's types load it when an env is made), so a training box or a robot computer
without it still trains, runs the policy and drives the hardware.

It changes nothing of LeRobot unless asked: with ``LEROBOT_LHI_READING_PATCHES=1`` in the environment (what
``lerobot-lhi reproduce`` sets for its commands) it installs the two reading patches of ``lerobot_compat.reading``
(``column_delta_queries``: the same samples, read without decoding image columns nobody asked for, for every policy
of the process, LeRobot's own included; ``unread_training_images``: inside lerobot-train, our stage 2, which reads
features from its table, gets batches without the cameras).
"""

from lerobot_lhi.env import lerobot_env  # noqa: F401
from lerobot_lhi.lerobot_compat import reading
from lerobot_lhi.policy import configuration_lhi  # noqa: F401
from lerobot_lhi.robots import cameras, config_sim_wire, config_xarm6, teleoperators  # noqa: F401

if reading.reading_patches_requested():
    reading.install_reading_patches()
