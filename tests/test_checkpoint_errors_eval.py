"""A broken checkpoint under LeRobot's own `lerobot-eval` (which loads it through `LHIPolicy.from_pretrained`) is
reported as the checkpoint's problem, naming the file and the field.

lerobot-eval prints a traceback for any exception (LeRobot's script, not ours), so around our message one is
unavoidable; what is asserted is that its last line, the exception, is our message: the file's path and the field,
no `size mismatch`, no draccus `Couldn't instantiate class LHIConfig`."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_lhi.errors import CheckpointError, UserError, check_checkpoint

BIN = Path(sys.executable).parent
SIZE = 48


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A baseline-CNN checkpoint (so that a config.json without `extractor` would become CNN², the default) and its
    broken copies: `extractor` gone, an invalid value, half the weights, an ACT config.json beside our weights."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig

    from lerobot_lhi.policy.configuration_lhi import LEFT, RIGHT, LHIConfig
    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    base = tmp_path_factory.mktemp("checkpoints")
    img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, SIZE, SIZE))
    cfg = LHIConfig(
        input_features={LEFT: img, RIGHT: img},
        extractor="cnn",
        device="cpu",
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))},
    )
    LHIPolicy(cfg).save_pretrained(base / "good")
    config = json.loads((base / "good" / "config.json").read_text())

    def copy(name, edit=None):
        shutil.copytree(base / "good", base / name)
        if edit is not None:
            edited = dict(config)
            edit(edited)
            (base / name / "config.json").write_text(json.dumps(edited))

    copy("no_extractor", lambda c: c.pop("extractor"))
    copy("bad_value", lambda c: c.update(extractor="resnet9000"))
    copy("truncated")
    weights = base / "truncated" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    copy("act_config")
    ACTConfig(input_features={}, output_features={})._save_pretrained(base / "act_config")
    act = json.loads((base / "act_config" / "config.json").read_text())
    act.update(input_features=config["input_features"], output_features=config["output_features"])
    (base / "act_config" / "config.json").write_text(json.dumps(act))
    return base


def _eval(tmp_path, ck: Path, *extra: str) -> tuple[int, str]:
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parents[1]), env.get("PYTHONPATH", "")])
    cmd = [
        str(BIN / "lerobot-eval"),
        "--env.type=wire_insertion",
        f"--policy.path={ck}",
        "--env.reference_images=false",
        f"--env.image_size={SIZE}",
        "--env.episode_length=4",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--policy.device=cpu",
        f"--output_dir={tmp_path / 'eval'}",
        *extra,
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    return proc.returncode, proc.stderr


@pytest.mark.parametrize(
    "name, last_line",
    [
        ("no_extractor", "UserError: --policy.path: {ck}/config.json is a 'lhi' config without extractor"),
        ("bad_value", "CheckpointError: {ck}/config.json: extractor: got 'resnet9000'; expected one of cnn"),
        ("truncated", "UserError: --policy.path: {ck}/model.safetensors is unreadable"),
    ],
)
def test_lerobot_eval_ends_in_the_checkpoints_problem(checkpoints, tmp_path, name, last_line):
    ck = checkpoints / name
    code, err = _eval(tmp_path, ck)
    last = [line for line in err.splitlines() if line.strip()][-1]
    assert code != 0 and last.startswith("lerobot_lhi.errors."), err[-2000:]
    assert last_line.format(ck=ck) in last, last
    assert "size mismatch" not in err and "Couldn't instantiate" not in err


def test_a_flag_the_user_passed_is_named_as_the_flag(checkpoints):
    """`--policy.path=... --policy.extractor=...`: the bad value is the flag's, not the file's."""
    from lerobot.configs.policies import PreTrainedConfig

    with pytest.raises(Exception) as e:
        PreTrainedConfig.from_pretrained(str(checkpoints / "good"), cli_overrides=["--extractor=resnet9000"])
    cause = e.value.__cause__
    assert isinstance(cause, UserError) and str(cause).startswith("--policy.extractor: got 'resnet9000'")
    with pytest.raises(CheckpointError, match=r"bad_value/config.json: extractor: got 'resnet9000'"):
        PreTrainedConfig.from_pretrained(str(checkpoints / "bad_value"), cli_overrides=["--device=cpu"])


def test_an_act_config_beside_our_weights_is_named_before_anything_is_built(checkpoints):
    """Our commands check the checkpoint first: ACT's config would build ACT (which downloads its backbone) before
    reading weights it cannot load. (Under lerobot-eval LeRobot builds ACT itself; no code of ours runs there.)"""
    ck = checkpoints / "act_config"
    with pytest.raises(UserError) as e:
        check_checkpoint(ck)
    msg = str(e.value)
    assert f"{ck}/config.json names the policy type 'act'" in msg and "model.extractor.*" in msg, msg


def test_our_weights_start_with_the_names_the_check_knows(checkpoints):
    from safetensors import safe_open

    from lerobot_lhi.errors import LHI_WEIGHT_PREFIXES

    with safe_open(str(checkpoints / "good" / "model.safetensors"), framework="pt") as f:
        keys = list(f.keys())
    assert all(any(k.startswith(p) for k in keys) for p in LHI_WEIGHT_PREFIXES)
    assert check_checkpoint(checkpoints / "good")["type"] == "lhi"
