"""Each layer loads where the other layers' dependencies are missing: the policy without MuJoCo (a training box, a
robot computer), the scene and its gymnasium env without LeRobot. Each check runs in a fresh interpreter whose
import system raises ModuleNotFoundError for the blocked package, exactly what an absent install gives."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

_BLOCK = """
import sys

class _Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)

sys.meta_path.insert(0, _Absent())
"""


def _run_without(blocked: set[str], code: str) -> str:
    src = _BLOCK.format(blocked=blocked) + textwrap.dedent(code)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_the_block_itself_bites():
    """The hook really makes a package unimportable (else the tests below would prove nothing)."""
    out = _run_without({"mujoco"}, """
        try:
            import lerobot_lhi.scene.world
        except ModuleNotFoundError as e:
            print("blocked", e.name)
    """)
    assert out.strip() == "blocked mujoco"


def test_policy_trains_and_acts_without_mujoco():
    out = _run_without({"mujoco"}, """
        import sys
        import torch
        from lerobot.configs.types import FeatureType, PolicyFeature

        from lerobot_lhi.policy.configuration_lhi import LHIConfig
        from lerobot_lhi.policy.modeling_lhi import LHIPolicy

        img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, 64, 64))
        cfg = LHIConfig(device="cpu", input_features={"observation.images.left": img, "observation.images.right": img},
                        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))})
        policy = LHIPolicy(cfg)
        batch = {"observation.images.left": torch.rand(2, 3, 64, 64), "observation.images.right": torch.rand(2, 3, 64, 64),
                 "action": torch.zeros(2, 3)}
        loss, _ = policy.forward(batch)
        loss.backward()
        assert policy.select_action(batch).shape == (2, 3)
        ours = sorted(m for m in sys.modules if m.startswith(("lerobot_lhi.scene", "lerobot_lhi.env", "lerobot_lhi.operators")))
        print("loaded:", ours)
    """)
    assert out.strip() == "loaded: []"


def test_discovery_registers_policy_and_hardware_without_mujoco():
    out = _run_without({"mujoco"}, """
        import sys
        from lerobot.cameras.configs import CameraConfig
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.robots.config import RobotConfig
        from lerobot.teleoperators.config import TeleoperatorConfig
        from lerobot.utils.import_utils import register_third_party_plugins

        from lerobot.envs.configs import EnvConfig

        register_third_party_plugins()  # what lerobot-train / lerobot-record run first: imports lerobot_policy_lhi
        print("lerobot_policy_lhi" in sys.modules, "lhi" in PreTrainedConfig.get_known_choices(),
              "lhi_xarm6" in RobotConfig.get_known_choices(), "geomagic_touch" in TeleoperatorConfig.get_known_choices(),
              "zed_mini" in CameraConfig.get_known_choices(), "wire_insertion" in EnvConfig.get_known_choices())
    """)
    assert out.split() == ["True"] * 6  # the scene's EnvConfig registers too: only gym.make loads MuJoCo


def test_discovery_registers_everything_with_mujoco():
    out = _run_without(set(), """
        import gymnasium as gym
        from lerobot.envs.configs import EnvConfig
        from lerobot.robots.config import RobotConfig
        from lerobot.teleoperators.config import TeleoperatorConfig
        from lerobot.utils.import_utils import register_third_party_plugins

        register_third_party_plugins()
        print("wire_insertion" in EnvConfig.get_known_choices(), "lerobot_lhi/WireInsertion-v0" in gym.registry,
              "lhi_sim_wire" in RobotConfig.get_known_choices(), "lhi_sim_oracle" in TeleoperatorConfig.get_known_choices())
    """)
    assert out.split() == ["True"] * 4


def test_scene_and_gym_env_run_without_lerobot():
    out = _run_without({"lerobot"}, """
        import sys
        import gymnasium as gym
        import numpy as np

        import lerobot_lhi.scene
        from lerobot_lhi.env import GYM_ID

        env = gym.make(GYM_ID, render_images=False)
        env.reset(seed=0)
        _, _, terminated, truncated, info = env.step(np.array([5.0, 0.0, 0.0], dtype=np.float32))
        assert not (terminated or truncated) and info["failure"] is None
        print("lerobot loaded:", any(m == "lerobot" or m.startswith("lerobot.") for m in sys.modules))
    """)
    assert out.strip() == "lerobot loaded: False"
