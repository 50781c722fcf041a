"""The env plugin through lerobot's own machinery: discovery, CLI parsing, make_env, envs/*.json."""

from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
import pytest
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env
from lerobot.envs.utils import preprocess_observation

from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig

ENVS_DIR = Path(__file__).resolve().parents[1] / "envs"


@dataclass
class _Cli:
    env: EnvConfig = field(default_factory=WireInsertionEnvConfig)


def test_discovery_registers_the_env_type():
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # what lerobot-eval runs before parsing
    assert EnvConfig.get_choice_class("wire_insertion") is WireInsertionEnvConfig


def test_cli_parsing_and_features():
    cfg = draccus.parse(
        _Cli, args=["--env.type=wire_insertion", "--env.lighting=night", "--env.reference_images=false"]
    ).env
    assert isinstance(cfg, WireInsertionEnvConfig) and cfg.lighting == "night"
    assert cfg.gym_id == "lerobot_lhi/WireInsertion-v0"
    assert set(cfg.features_map.values()) == {
        "action",
        "observation.state",
        "observation.images.left",
        "observation.images.right",
    }
    assert set(cfg.features) == set(cfg.features_map)  # lerobot needs a map entry for every feature


@pytest.mark.parametrize("path", sorted(ENVS_DIR.glob("*.json")), ids=lambda p: p.stem)
def test_eval_configs_parse(path, monkeypatch):
    """envs/*.json are lerobot-eval --config_path files (an EvalPipelineConfig as JSON)."""
    from lerobot.configs.eval import EvalPipelineConfig

    monkeypatch.setattr("sys.argv", ["lerobot-eval"])
    cfg = draccus.parse(EvalPipelineConfig, config_path=str(path), args=[])
    assert isinstance(cfg.env, WireInsertionEnvConfig) and cfg.env.lighting == path.stem
    assert cfg.eval.n_episodes == 36  # the paper's trials per condition (Table 4)


def test_make_env_and_lerobot_observation():
    cfg = WireInsertionEnvConfig(lighting="sunny", episode_length=3)
    vec = make_env(cfg, n_envs=1)["wire_insertion"][0]
    obs, info = vec.reset(seed=[0])
    batch = preprocess_observation(obs)
    assert set(batch) == {
        "observation.state",
        "observation.images.left",
        "observation.images.right",
        "observation.images.left_ref",
        "observation.images.right_ref",
    }
    assert tuple(batch["observation.images.left"].shape) == (1, 3, 128, 128)
    assert vec.call("_max_episode_steps") == (3,) and vec.call("task_description")[0].startswith(
        "insert the wire"
    )
    for _ in range(3):
        obs, rew, term, trunc, info = vec.step(np.zeros((1, 3), np.float32))
    assert trunc[0] and "is_success" in info["final_info"]
    vec.close()
