"""`lerobot-lhi label` on datasets written by LeRobot's own DAgger rollout (``DAggerStrategy`` on the sim robot):
the labels against the source's ``intervention`` column, in place and into a new root, the source untouched on
failure, LeRobot's corrections-only mode, and (slow) stage-1 + stage-2 lerobot-train on the result."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from dagger_recording import record_dagger  # noqa: E402

from lerobot_lhi.recording import (
    features as F,  # noqa: E402
    relabel,  # noqa: E402
)
from lerobot_lhi.recording.relabel import LabelConfig, LabelError, label  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _tree_hash(root: Path) -> dict:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/x", root=root)


def _col(ds, key) -> np.ndarray:
    return np.stack([np.asarray(v) for v in ds.hf_dataset[key]]).reshape(len(ds.hf_dataset), -1)


@pytest.fixture(scope="module")
def weak(tmp_path_factory):
    from act_fixtures import save_untrained_act

    return save_untrained_act(tmp_path_factory.mktemp("weak") / "act", 64, ("left", "right"))


@pytest.fixture(scope="module")
def dagger(tmp_path_factory, weak):
    """LeRobot's DAgger with record_autonomous=true: autonomous and correction frames, two episodes."""
    root = tmp_path_factory.mktemp("dagger") / "rollout_dagger"
    record_dagger(root, weak, record_autonomous=True)
    return root


def test_dagger_dataset_is_lerobots(dagger):
    ds = _load(dagger)
    c = _col(ds, F.INTERVENTION).reshape(-1)
    assert ds.meta.total_episodes == 2 and c.any() and not c.all()  # both phases recorded
    assert ds.meta.features[F.ACTION]["names"] == ["x.vel", "y.vel", "z.vel"]
    assert F.INTERVENTION_LABEL not in ds.meta.features


def test_label_into_new_root(dagger, tmp_path):
    before = _tree_hash(dagger)
    out = tmp_path / "labelled"
    summary = label(LabelConfig(root=str(dagger), output_root=str(out)))
    assert _tree_hash(dagger) == before  # the source is read only
    src, ds = _load(dagger), _load(out)
    assert (ds.meta.total_episodes, ds.meta.total_frames) == (src.meta.total_episodes, src.meta.total_frames)
    c = _col(src, F.INTERVENTION).reshape(-1).astype(bool)
    ep = _col(src, "episode_index").reshape(-1)
    action = _col(src, F.ACTION)
    np.testing.assert_array_equal(_col(ds, F.INTERVENTION_LABEL).reshape(-1), c.astype(np.float32))
    # recovery steps: n..1 over each maximal run of corrections within an episode, 0 elsewhere
    k = _col(ds, F.RECOVERY_STEPS).reshape(-1)
    assert np.all(k[~c] == 0)
    for e in np.unique(ep):
        ce, ke = c[ep == e], k[ep == e]
        starts = np.flatnonzero(ce & ~np.r_[False, ce[:-1]])
        for s in starts:
            n = int(ke[s])
            assert n >= 1 and ce[s : s + n].all() and (s + n == len(ce) or not ce[s + n])
            np.testing.assert_array_equal(ke[s : s + n], np.arange(n, 0, -1))
    assert summary.segments >= 2 and summary.intervention_frames == int(c.sum())
    pa = _col(ds, F.POLICY_ACTION)
    np.testing.assert_allclose(pa[~c], action[~c])
    assert np.all(pa[c] == 0)
    np.testing.assert_allclose(_col(ds, F.EXECUTED_ACTION), action)
    done = _col(ds, F.DONE).reshape(-1)
    assert done.sum() == ds.meta.total_episodes and done[-1]
    assert abs(float(ds.meta.stats[F.INTERVENTION_LABEL]["mean"][0]) - c.mean()) < 1e-6
    assert float(ds.meta.stats[F.RECOVERY_STEPS]["max"][0]) == k.max()
    item = ds[int(np.flatnonzero(c)[0])]  # frames decode with the labels (what lerobot-train reads)
    assert float(item[F.INTERVENTION_LABEL]) == 1.0 and item["observation.images.left"].shape == (3, 64, 64)


def test_label_in_place_then_refuses_twice(dagger, tmp_path):
    root = tmp_path / "inplace"
    shutil.copytree(dagger, root)
    label(LabelConfig(root=str(root)))
    assert F.RECOVERY_STEPS in _load(root).meta.features
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inplace"]  # no temporary folders left
    after = _tree_hash(root)
    with pytest.raises(LabelError, match="already"):
        label(LabelConfig(root=str(root)))
    assert _tree_hash(root) == after


@pytest.mark.parametrize("in_place", [True, False])
def test_failure_leaves_the_source_untouched(dagger, tmp_path, monkeypatch, in_place):
    root = tmp_path / "src"
    shutil.copytree(dagger, root)
    before = _tree_hash(root)

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(relabel, "_write_stats", broken)  # fails after LeRobot wrote the labelled copy
    out = None if in_place else str(tmp_path / "out")
    with pytest.raises(OSError, match="disk full"):
        label(LabelConfig(root=str(root), output_root=out))
    assert _tree_hash(root) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src"]


def test_rejects_what_is_not_dagger_data(tmp_path):
    from policy_fixtures import make_dataset

    lhi = make_dataset(tmp_path / "ours", n_episodes=1, ep_len=4, lhi=True)  # ours: labelled already
    with pytest.raises(LabelError, match="already"):
        label(LabelConfig(root=str(lhi.root), output_root=str(tmp_path / "o1")))
    plain = make_dataset(tmp_path / "plain", n_episodes=1, ep_len=4, drop=("intervention",))
    with pytest.raises(LabelError, match="strategy.type=dagger"):
        label(LabelConfig(root=str(plain.root), output_root=str(tmp_path / "o2")))
    with pytest.raises(LabelError, match="exists"):
        label(LabelConfig(root=str(plain.root), output_root=str(tmp_path / "plain")))
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_corrections_only_dagger(weak, tmp_path):
    """LeRobot's default DAgger mode: only corrections are recorded, one episode each."""
    root = tmp_path / "rollout_corr"
    record_dagger(root, weak, record_autonomous=False, duration_s=3.6, episode_s=None)
    out = tmp_path / "labelled"
    summary = label(LabelConfig(root=str(root), output_root=str(out)))
    ds = _load(out)
    assert ds.meta.total_episodes == 2 and summary.segments == 2 and summary.policy_action_frames == 0
    ep, k = _col(ds, "episode_index").reshape(-1), _col(ds, F.RECOVERY_STEPS).reshape(-1)
    for e in range(2):
        np.testing.assert_array_equal(k[ep == e], np.arange((ep == e).sum(), 0, -1))


@pytest.mark.slow
def test_stage1_and_stage2_train_on_labelled_dagger(dagger, tmp_path):
    out = tmp_path / "labelled"
    r = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-lhi"),
            "label",
            f"--root={dagger}",
            f"--output_root={out}",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    assert r.returncode == 0 and "intervention segments" in r.stdout, r.stdout + r.stderr[-3000:]
    env = dict(os.environ, HF_LEROBOT_HOME=str(tmp_path / "hfl"), HF_HUB_OFFLINE="1", WANDB_MODE="disabled")
    common = [
        str(Path(sys.executable).parent / "lerobot-train"),
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--num_workers=0",
        "--dataset.video_backend=pyav",
        "--dataset.repo_id=local/dagger",
        "--log_freq=1",
        "--batch_size=4",
        f"--dataset.root={out}",
        "--steps=2",
    ]
    r = subprocess.run(
        [
            *common,
            "--policy.type=lhi",
            "--policy.stage=insertion",
            "--policy.extractor=cnn2",
            "--policy.use_reference_images=false",
            f"--output_dir={tmp_path / 's1'}",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    r = subprocess.run(
        [
            *common,
            f"--policy.path={tmp_path / 's1/checkpoints/last/pretrained_model'}",
            "--policy.stage=recovery",
            "--policy.classifier=lstm",
            "--policy.lstm_window=5",
            f"--output_dir={tmp_path / 's2'}",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=300,
    )
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-3000:]
    assert "labels_seen:1.000" in log and "bce:" in log and "rmse_k:" in log


@pytest.mark.slow
def test_lerobot_rollout_dagger_cli_then_label(weak, tmp_path):
    """`lerobot-rollout --strategy.type=dagger` itself (plugin discovery, its terminal key listener), then label."""
    from dagger_recording import record_dagger_cli

    root = tmp_path / "rollout_cli"
    log = record_dagger_cli(root, weak, tmp_path / "rollout.log")
    assert "Robot connected: lhi_sim_wire" in log and "paused -> correcting" in log
    summary = label(LabelConfig(root=str(root)))
    assert summary.segments == 1 and 0 < summary.intervention_frames < summary.frames


def test_image_storage_labels_match_the_recorders(tmp_path):
    """PNG-in-parquet storage too; and the labels equal what our own LHI recorder writes for the same c_t."""
    from policy_fixtures import make_dataset

    labels = (F.INTERVENTION_LABEL, F.RECOVERY_STEPS, F.POLICY_ACTION, F.EXECUTED_ACTION, F.NOISE_ANGLES)
    ours = make_dataset(tmp_path / "ours", n_episodes=3, ep_len=10, lhi=True, seed=4)
    bare = make_dataset(tmp_path / "bare", n_episodes=3, ep_len=10, lhi=True, seed=4, drop=labels)
    label(LabelConfig(root=str(bare.root)))
    a, b = _load(ours.root), _load(bare.root)
    for key in (F.INTERVENTION_LABEL, F.RECOVERY_STEPS):
        np.testing.assert_array_equal(_col(a, key), _col(b, key), err_msg=key)
    np.testing.assert_array_equal(b[5]["observation.images.left"], a[5]["observation.images.left"])


KILLED_LABEL = """
import os, signal, sys
from lerobot_lhi.recording import relabel
def killed(*args):  # a kill once LeRobot has written the whole hidden copy
    os.kill(os.getpid(), signal.SIGTERM)
relabel._write_stats = killed
relabel.main(sys.argv[1:])
"""


def test_label_cli_quiet_one_line_errors_and_no_copy_after_a_kill(tmp_path):
    from policy_fixtures import make_dataset

    labels = (F.INTERVENTION_LABEL, F.RECOVERY_STEPS, F.POLICY_ACTION, F.EXECUTED_ACTION, F.NOISE_ANGLES)
    src = make_dataset(
        tmp_path / "src", n_episodes=2, ep_len=5, image_size=32, lhi=True, use_videos=True, drop=labels
    ).root
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    cli = [sys.executable, "-m", "lerobot_lhi.cli", "label"]
    before = _tree_hash(src)
    r = subprocess.run(
        [sys.executable, "-c", KILLED_LABEL, f"--root={src}"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode != 0 and _tree_hash(src) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src"], "a hidden copy was left"
    r = subprocess.run(
        [*cli, f"--root={src}", f"--output_root={tmp_path / 'out'}"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    # the summary alone: no torchcodec tracebacks, no progress bars
    assert (
        r.stdout.strip().startswith("labelled ") and len((r.stdout + r.stderr).strip().splitlines()) == 1
    ), r.stdout + r.stderr
    assert subprocess.run([*cli, "--help"], capture_output=True, text=True, env=env).stdout.startswith(
        "usage: lerobot-lhi label"
    )
    for broken in ("", '{"codebase_version": "v3.0", "feat'):
        (src / "meta" / "info.json").write_text(broken)
        r = subprocess.run(
            [*cli, f"--root={src}", f"--output_root={tmp_path / 'o2'}"],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-3000:]
        assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "meta/info.json" in r.stderr
