"""`lerobot-eval --env.type=wire_insertion --policy.path=...` with a stock LeRobot policy (ACT).

Default suite: an untrained tiny ACT checkpoint whose inputs match the env (left/right + state) goes through the real
lerobot-eval CLI. Slow: the full chain, a tiny oracle-recorded dataset -> lerobot-train (ACT, a few steps) ->
lerobot-eval.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

BIN = Path(sys.executable).parent
CAMS = ("left", "right")


def _env(tmp_path):
    return {
        **os.environ,
        "MUJOCO_GL": "egl",
        "HF_HUB_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
        "HF_HOME": str(tmp_path / "hf"),
        "HF_LEROBOT_HOME": str(tmp_path / "lerobot"),
    }


def _tiny_act(**kw):
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig

    inputs = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, 64, 64)) for c in CAMS}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (3,))
    return ACTConfig(
        input_features=inputs,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (3,))},
        pretrained_backbone_weights=None,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        chunk_size=5,
        n_action_steps=5,
        device="cpu",
        push_to_hub=False,
        **kw,
    )


def _eval(tmp_path, policy_dir, n_episodes=1, extra=(), batch_size=1, name="eval"):
    out = tmp_path / name
    cmd = [
        str(BIN / "lerobot-eval"),
        "--env.type=wire_insertion",
        f"--policy.path={policy_dir}",
        "--env.reference_images=false",
        "--env.episode_length=12",
        f"--eval.n_episodes={n_episodes}",
        f"--eval.batch_size={batch_size}",
        "--policy.device=cpu",
        f"--output_dir={out}",
        *extra,
    ]
    proc = subprocess.run(cmd, env=_env(tmp_path), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert list((out / "videos").rglob("*.mp4"))
    return info


def test_lerobot_eval_runs_a_stock_act_checkpoint(tmp_path):
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    cfg = _tiny_act()
    stats = {
        f"observation.images.{c}": {"mean": torch.full((3, 1, 1), 0.3), "std": torch.full((3, 1, 1), 0.2)}
        for c in CAMS
    }
    stats |= {
        "observation.state": {"mean": torch.tensor([-40.0, 0, 0]), "std": torch.tensor([5.0, 3, 3])},
        "action": {"mean": torch.tensor([8.0, 0, 0]), "std": torch.tensor([4.0, 3, 3])},
    }
    policy = ACTPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    d = tmp_path / "act"
    for obj in (policy, pre, post):
        obj.save_pretrained(d)
    # one env, then LeRobot's vector env (two envs in subprocesses): each seed's trajectory, state by state, is the
    # same, so a user with many cores evaluates many episodes at once and gets the same per-seed outcomes
    runs = {}
    for batch, extra in ((1, ()), (2, ("--eval.use_async_envs=true",))):
        log = tmp_path / f"steps_b{batch}.jsonl"
        info = _eval(
            tmp_path,
            d,
            n_episodes=4,
            batch_size=batch,
            name=f"eval_b{batch}",
            extra=(f"--env.step_log={log}", *extra),
        )
        assert info["overall"]["n_episodes"] == 4 and "pc_success" in info["overall"]
        per_seed: dict[int, list] = {}
        for line in log.read_text().splitlines():
            rec = json.loads(line)
            if rec["seed"] is not None:  # an autoreset's extra reset carries no seed
                per_seed.setdefault(rec["seed"], []).append((rec["t"], rec["tip_mm"], rec["inserted"]))
        runs[batch] = per_seed
    assert sorted(runs[1]) == sorted(runs[2]) and len(runs[1]) == 4, (sorted(runs[1]), sorted(runs[2]))
    for seed, states in runs[1].items():
        other = runs[2][seed]
        assert [t for t, _, _ in states] == [t for t, _, _ in other], seed
        assert [i for _, _, i in states] == [i for _, _, i in other], seed
        np.testing.assert_allclose(
            [p for _, p, _ in states], [p for _, p, _ in other], atol=1e-3, err_msg=str(seed)
        )
    # the policy moved the tip: the comparison is of trajectories, not of four resting starts
    assert any(np.ptp([p[0] for _, p, _ in states]) > 0.05 for states in runs[1].values())


@pytest.mark.slow
def test_record_train_eval_with_act(tmp_path):
    """Tiny oracle-recorded dataset -> lerobot-train --policy.type=act (a few steps) -> lerobot-eval."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_lhi.env.gym_env import CONTROL_HZ, TASK, WireInsertionEnv
    from lerobot_lhi.operators.oracle import OracleOperator

    cam = {"dtype": "image", "shape": (64, 64, 3), "names": ["height", "width", "channels"]}
    feats = {f"observation.images.{c}": dict(cam) for c in CAMS}
    feats |= {
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
        "action": {"dtype": "float32", "shape": (3,), "names": ["vx", "vy", "vz"]},
    }
    root = tmp_path / "ds"
    ds = LeRobotDataset.create(
        repo_id="local/wire_tiny",
        fps=CONTROL_HZ,
        features=feats,
        root=root,
        use_videos=False,
        image_writer_threads=0,
    )
    env, op = WireInsertionEnv(reference_images=False), OracleOperator(human_like=True)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        op.reset(seed)
        done = False
        while not done:
            cmd = op.act(obs, env.scene_state())
            ds.add_frame(
                {
                    "observation.images.left": obs["pixels"]["left"],
                    "observation.images.right": obs["pixels"]["right"],
                    "observation.state": obs["agent_pos"],
                    "action": cmd.velocity,
                    "task": TASK,
                }
            )
            obs, _, term, trunc, _ = env.step(cmd.velocity)
            done = term or trunc
        ds.save_episode()
    ds.finalize()
    train = tmp_path / "train"
    cmd = [
        str(BIN / "lerobot-train"),
        "--policy.type=act",
        "--dataset.repo_id=local/wire_tiny",
        f"--dataset.root={root}",
        "--steps=4",
        "--batch_size=4",
        "--num_workers=0",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.chunk_size=5",
        "--policy.n_action_steps=5",
        "--dataset.use_imagenet_stats=false",
        f"--output_dir={train}",
        "--log_freq=2",
    ]
    proc = subprocess.run(cmd, env=_env(tmp_path), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    info = _eval(tmp_path, train / "checkpoints" / "last" / "pretrained_model", n_episodes=2)
    assert info["overall"]["n_episodes"] == 2
    assert np.isfinite(info["overall"]["avg_sum_reward"])
