"""Slow: record manual → lerobot-train a tiny stock ACT → LHI recording with that checkpoint as the weak model."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, PolicyOptions, RecordConfig, record


@pytest.mark.slow
def test_lerobot_train_checkpoint_as_weak_model(tmp_path):
    manual = tmp_path / "manual"
    record(
        RecordConfig(
            mode="manual",
            episodes=3,
            progress=False,
            env=EnvOptions(image_size=32),
            dataset=DatasetOptions(repo_id="local/slow_manual", root=str(manual)),
        )
    )
    out = tmp_path / "train"
    train = Path(sys.executable).with_name("lerobot-train")
    cmd = [
        str(train),
        "--policy.type=act",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.use_vae=false",
        "--policy.chunk_size=10",
        "--policy.n_action_steps=10",
        "--policy.pretrained_backbone_weights=null",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/slow_manual",
        f"--dataset.root={manual}",
        "--dataset.video_backend=pyav",
        "--dataset.use_imagenet_stats=false",
        f"--output_dir={out}",
        "--steps=2",
        "--batch_size=4",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        "--wandb.enable=false",
    ]
    r = subprocess.run(
        cmd,
        env={**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_CACHE": str(tmp_path / "hf_datasets_cache")},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    s = record(
        RecordConfig(
            mode="lhi",
            episodes=2,
            progress=False,
            policy=PolicyOptions(path=str(ckpt)),
            env=EnvOptions(image_size=32, max_episode_steps=100),
            dataset=DatasetOptions(repo_id="local/slow_lhi", root=str(tmp_path / "lhi")),
        )
    )
    assert s.dataset_episodes == 2 and s.frames > 0
