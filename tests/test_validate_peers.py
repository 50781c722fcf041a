"""One checkpoint rule for every model: `validate` scores LeRobot's own policies (ACT, Diffusion) like ours.

Tiny untrained checkpoints written with LeRobot's save_pretrained on a synthetic set with the project's schema; the
scores are checked against a forward pass computed here by hand (ACT) and for identical noise draws (Diffusion).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from policy_fixtures import make_dataset  # noqa: E402

CAMS = ("observation.images.left", "observation.images.right")
CHUNK = 4


def _inputs():
    from lerobot.configs import FeatureType, PolicyFeature

    feats = {c: PolicyFeature(FeatureType.VISUAL, (3, 32, 32)) for c in CAMS}
    feats["observation.state"] = PolicyFeature(FeatureType.STATE, (3,))
    return feats, {"action": PolicyFeature(FeatureType.ACTION, (3,))}


def _act():
    from lerobot.policies.act.configuration_act import ACTConfig

    inputs, outputs = _inputs()
    return ACTConfig(
        input_features=inputs,
        output_features=outputs,
        pretrained_backbone_weights=None,
        dim_model=16,
        n_heads=2,
        dim_feedforward=32,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        chunk_size=CHUNK,
        n_action_steps=1,
        device="cpu",
        push_to_hub=False,
    )


def _diffusion():
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    inputs, outputs = _inputs()
    return DiffusionConfig(
        input_features=inputs,
        output_features=outputs,
        pretrained_backbone_weights=None,
        horizon=8,
        n_action_steps=4,
        n_obs_steps=2,
        crop_shape=None,
        down_dims=(16, 32),
        use_group_norm=True,
        num_train_timesteps=20,
        device="cpu",
        push_to_hub=False,
    )


def _save_run(run_dir: Path, cfg, stats, seeds: list[int]) -> list[Path]:
    """A lerobot-train-shaped run folder: one checkpoints/<step>/pretrained_model per seed (same seed: same weights)."""
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    cks = []
    for step, seed in enumerate(seeds, start=1):
        torch.manual_seed(seed)
        policy = get_policy_class(cfg.type)(cfg)
        pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
        ck = run_dir / "checkpoints" / f"{step:06d}" / "pretrained_model"
        for obj in (policy, pre, post):
            obj.save_pretrained(ck)
        cks.append(ck)
    return cks


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("val_peers") / "ds", n_episodes=3, ep_len=8, image_size=32)


def test_a_peer_run_is_scored_in_a_fresh_process(ds, tmp_path):
    """`lerobot-lhi validate` on an ACT run, alone: the policy type must be known without anything imported before
    (in this test process LeRobot's policies are already imported, which hid that it was not)."""
    import subprocess

    _save_run(tmp_path / "act", _act(), ds.meta.stats, seeds=[0, 1])
    cli = Path(sys.executable).parent / "lerobot-lhi"
    out = subprocess.run(
        [
            str(cli),
            "validate",
            f"--run_dir={tmp_path / 'act'}",
            f"--dataset_root={ds.root}",
            f"--dataset_repo_id={ds.repo_id}",
            "--episodes=[2]",
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    selected = json.loads((tmp_path / "act" / "selected.json").read_text())
    assert [s["type"] for s in selected["scores"]] == ["act", "act"]


def test_act_is_scored_on_its_action_chunks(ds, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_lhi.policy.validate import select_best

    cks = _save_run(tmp_path / "act", _act(), ds.meta.stats, seeds=[0, 1])
    res = select_best(tmp_path / "act", ds.root, ds.repo_id, episodes=[2], batch_size=3)
    assert [s["checkpoint"] for s in res["scores"]] == [str(c) for c in cks]
    assert all(s["n_frames"] == 8 and s["type"] == "act" for s in res["scores"])
    assert res["val_loss"] == min(s["val_loss"] for s in res["scores"])
    assert json.loads((tmp_path / "act" / "selected.json").read_text())["checkpoint"] == res["checkpoint"]
    # by hand: chunks of CHUNK future actions (padded past the episode's end), the saved preprocessor, eval mode
    held = LeRobotDataset(
        ds.repo_id,
        root=ds.root,
        episodes=[2],
        delta_timestamps={"action": [i / ds.meta.fps for i in range(CHUNK)]},
    )
    batch = next(iter(torch.utils.data.DataLoader(held, batch_size=8)))
    assert batch["action"].shape == (8, CHUNK, 3) and batch["action_is_pad"][-1, 1:].all()
    policy = ACTPolicy.from_pretrained(str(cks[1])).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(cks[1]))
    with torch.no_grad():
        want = float(policy.forward(pre(batch))[0])
    # one batch of 8 vs batches of 3, 3, 2 (a frame-weighted mean of masked means): equal up to the padding split
    assert res["scores"][1]["val_loss"] == pytest.approx(want, rel=0.05)
    one = select_best(tmp_path / "act", ds.root, ds.repo_id, episodes=[2], batch_size=8, write_selected=False)
    assert one["scores"][1]["val_loss"] == pytest.approx(want, rel=1e-5)


def test_diffusion_checkpoints_are_compared_on_the_same_noise(ds, tmp_path):
    from lerobot_lhi.policy.validate import select_best

    # checkpoints 1 and 3 hold the same weights: only identical noise and timestep draws give them one score
    _save_run(tmp_path / "diff", _diffusion(), ds.meta.stats, seeds=[0, 1, 0])
    res = select_best(tmp_path / "diff", ds.root, ds.repo_id, episodes=[1, 2], batch_size=4)
    a, b, c = (s["val_loss"] for s in res["scores"])
    assert a == c and a != b and all(s["n_frames"] == 16 for s in res["scores"])
    assert res["checkpoint"] == res["scores"][2 if a <= b else 1]["checkpoint"]  # ties: the later checkpoint
    other = select_best(
        tmp_path / "diff", ds.root, ds.repo_id, episodes=[1, 2], batch_size=4, seed=1, write_selected=False
    )
    assert other["scores"][0]["val_loss"] != a  # the seed is what fixes the draws
