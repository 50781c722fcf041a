"""Real lerobot-train runs of the LHI policy on tiny synthetic datasets (the project's schema):
stage 1 fresh, stage 2 from the stage-1 checkpoint (--policy.path and a policies/*.json with
--policy.pretrained_path), --resume, the delta-window path, and missing-feature errors at start."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

sys.path.insert(0, str(Path(__file__).parent))
from policy_fixtures import make_dataset  # noqa: E402

from lerobot_lhi.lerobot_compat.reading import READING_PATCHES_ENV  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TRAIN = str(Path(sys.executable).parent / "lerobot-train")
COMMON = [
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--num_workers=0",
    "--dataset.video_backend=pyav",
    "--dataset.repo_id=local/lhi_test",
    "--log_freq=1",
    "--batch_size=4",
]


def _env(tmp: Path) -> dict:
    env = dict(os.environ)
    # as lerobot-lhi reproduce runs lerobot-train
    env |= {
        "HF_HOME": str(tmp / "hf"),
        "HF_LEROBOT_HOME": str(tmp / "hf_lerobot"),
        "HF_HUB_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
        "MUJOCO_GL": "egl",
        "WANDB_MODE": "disabled",
        READING_PATCHES_ENV: "1",
    }
    return env


def train(tmp: Path, *args: str, ok: bool = True) -> str:
    r = subprocess.run(
        [TRAIN, *COMMON, *args], capture_output=True, text=True, env=_env(tmp), cwd=REPO, timeout=300
    )
    out = r.stdout + r.stderr
    if ok:
        assert r.returncode == 0, out[-4000:]
    else:
        assert r.returncode != 0, out[-2000:]
    return out


def last_log(out: str) -> dict:
    line = [ln for ln in out.splitlines() if " loss:" in ln][-1]
    return {kv.split(":")[0]: kv.split(":")[1] for kv in line[line.index("step:") :].split() if ":" in kv}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("policy_train")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    manual = make_dataset(tmp / "manual", n_episodes=3, ep_len=8, seed=0)
    lhi = make_dataset(tmp / "lhi", n_episodes=4, ep_len=10, lhi=True, seed=1)
    return tmp, manual.root, lhi.root


@pytest.fixture(scope="module")
def stage1(data):
    tmp, manual, _ = data
    out_dir = tmp / "s1"
    out = train(
        tmp,
        "--policy.type=lhi",
        "--policy.stage=insertion",
        "--policy.extractor=cnn2",
        f"--dataset.root={manual}",
        "--steps=4",
        f"--output_dir={out_dir}",
    )
    assert "rmse_ins" in last_log(out) and "not decoded" not in out  # stage 1 reads its cameras
    return out_dir / "checkpoints" / "last" / "pretrained_model"


def test_stage1_checkpoint(stage1):
    cfg = json.loads((stage1 / "config.json").read_text())
    assert cfg["type"] == "lhi" and cfg["stage"] == "insertion"
    assert "observation.intervention" not in cfg["input_features"]
    assert (stage1 / "model.safetensors").exists() and (stage1 / "policy_preprocessor.json").exists()


@pytest.fixture(scope="module")
def stage2(data, stage1):
    tmp, _, lhi = data
    out_dir = tmp / "s2"
    out = train(
        tmp,
        f"--policy.path={stage1}",
        "--policy.stage=recovery",
        "--policy.classifier=lstm",
        "--policy.lstm_window=5",
        f"--dataset.root={lhi}",
        "--steps=4",
        "--save_freq=2",
        f"--output_dir={out_dir}",
    )
    return out_dir, out


def test_stage2_from_policy_path_then_resume(data, stage1, stage2):
    tmp, _, lhi = data
    out_dir, out = stage2
    log = last_log(out)
    assert float(log["labels_seen"]) == 1.0 and "bce" in log and "rmse_k" in log
    assert "feature cache" in out  # single-frame loading, windows from the frozen-feature cache
    # the batches carry no camera: the table holds every frame's feature (lerobot_compat.unread_training_images)
    assert "observation.images.left, observation.images.right not decoded" in out
    ck = out_dir / "checkpoints" / "last" / "pretrained_model"
    a, b = load_file(stage1 / "model.safetensors"), load_file(ck / "model.safetensors")
    frozen = [k for k in a if k.startswith(("model.extractor.", "model.insertion."))]
    assert frozen and all(torch.equal(a[k], b[k]) for k in frozen)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("model.lstm_classifier."))
    assert json.loads((ck / "config.json").read_text())["stage"] == "recovery"
    # --resume from the step-2 checkpoint: labels still reach forward() (processors loaded from JSON)
    out = train(
        tmp,
        f"--config_path={out_dir / 'checkpoints' / '000002' / 'pretrained_model' / 'train_config.json'}",
        "--resume=true",
        "--steps=5",
    )
    log = last_log(out)
    assert log["step"] == "5" and float(log["labels_seen"]) == 1.0
    # model selection on a held-out episode: every checkpoint scored, selected.json written
    from lerobot_lhi.policy.validate import select_best

    res = select_best(out_dir, lhi, "local/lhi_test", episodes=[3])
    assert len(res["scores"]) == 3 and all(s["stage"] == "recovery" for s in res["scores"])
    assert res["val_loss"] == min(s["val_loss"] for s in res["scores"])
    assert json.loads((out_dir / "selected.json").read_text())["checkpoint"] == res["checkpoint"]


def test_lerobot_eval_in_bundled_env(data, stage2):
    """lerobot-eval loads the stage-2 checkpoint in a fresh process and runs Algorithm 3 in the bundled scene."""
    pytest.importorskip("lerobot_lhi.env.lerobot_env")
    tmp, _, _ = data
    ck = stage2[0] / "checkpoints" / "last" / "pretrained_model"
    out_dir = tmp / "eval"
    r = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-eval"),
            f"--policy.path={ck}",
            "--policy.device=cpu",
            "--policy.recovery_threshold=0.7",
            "--env.type=wire_insertion",
            "--env.image_size=64",  # what the synthetic training sets have (the scene's default is 128)
            f"--policy.trace_path={tmp / 'trace.jsonl'}",
            "--env.image_size=64",
            "--env.episode_length=40",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            f"--output_dir={out_dir}",
        ],
        capture_output=True,
        text=True,
        env=_env(tmp),
        cwd=REPO,
        timeout=300,
    )
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    info = json.loads((out_dir / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    trace = [json.loads(line) for line in (tmp / "trace.jsonl").read_text().splitlines()]
    assert len(trace) > 1 and {"p", "k", "recovery", "triggered"} <= set(trace[0])
    assert all(0.0 <= s["p"][0] <= 1.0 for s in trace)
    assert trace[0]["episode"] == 0 and trace[0]["t"] == 0


def test_stage2_json_config_and_delta_windows(data, stage1):
    tmp, _, lhi = data
    out = train(
        tmp,
        f"--config_path={REPO / 'policies' / 'stage2_cnn2_lstm5.json'}",
        f"--policy.pretrained_path={stage1}",
        f"--dataset.root={lhi}",
        "--steps=2",
        "--policy.stage2_feature_cache=false",
        f"--output_dir={tmp / 's2_delta'}",
    )
    log = last_log(out)
    assert float(log["labels_seen"]) == 1.0 and "feature cache" not in out and "not decoded" not in out


def test_missing_features_fail_at_start(data, stage1):
    tmp, manual, _ = data
    out = train(
        tmp,
        f"--policy.path={stage1}",
        "--policy.stage=recovery",
        f"--dataset.root={_no_labels(tmp)}",
        "--steps=2",
        f"--output_dir={tmp / 'bad1'}",
        ok=False,
    )
    assert "observation.intervention" in out and "Training:" not in out
    out = train(
        tmp,
        "--policy.type=lhi",
        "--policy.use_reference_images=true",
        f"--dataset.root={manual}",
        "--steps=2",
        f"--output_dir={tmp / 'bad2'}",
        ok=False,
    )
    assert "observation.images.left_ref" in out


def _no_labels(tmp: Path) -> Path:
    root = tmp / "nolabels"
    if not root.exists():
        make_dataset(
            root, n_episodes=1, ep_len=4, drop=("observation.intervention", "observation.recovery_steps")
        )
    return root


def test_policy_json_configs_parse():
    """Every policies/*.json is a valid lerobot-train --config_path (parsed by draccus, not run)."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.policies import ACTConfig, DiffusionConfig  # noqa: F401  (register act, diffusion)

    import lerobot_policy_lhi  # noqa: F401  (registers --policy.type=lhi, as LeRobot's plugin discovery does)

    files = sorted((REPO / "policies").glob("*.json"))
    assert len(files) >= 8
    for f in files:
        cfg = draccus.parse(TrainPipelineConfig, config_path=str(f), args=["--dataset.root=/nonexistent"])
        if f.name.startswith("peer_"):  # LeRobot's own policies as the reproduction runs them
            assert cfg.policy.type == f.stem.removeprefix("peer_"), f
            continue
        assert cfg.policy.type == "lhi", f
        assert cfg.policy.stage in ("insertion", "recovery"), f


@pytest.mark.slow
def test_video_dataset_stage1_and_stage2_cache(tmp_path):
    """Video (AV1) storage: stage 1, then stage 2 whose feature cache decodes the videos (DataLoader path)."""
    root = make_dataset(tmp_path / "vid", n_episodes=2, ep_len=10, lhi=True, use_videos=True).root
    train(
        tmp_path,
        "--policy.type=lhi",
        f"--dataset.root={root}",
        "--steps=2",
        f"--output_dir={tmp_path / 'v1'}",
    )
    ck = tmp_path / "v1" / "checkpoints" / "last" / "pretrained_model"
    out = train(
        tmp_path,
        f"--policy.path={ck}",
        "--policy.stage=recovery",
        f"--dataset.root={root}",
        "--steps=2",
        f"--output_dir={tmp_path / 'v2'}",
    )
    assert "feature cache: 20 frames" in out and float(last_log(out)["labels_seen"]) == 1.0
