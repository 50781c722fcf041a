"""Manual recording (Algorithm 1) into LeRobotDataset v3: loads back with the schema, clean labels, determinism,
bad input, resume."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_lhi.operators.noise import NoiseConfig, rotation_matrix
from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
from lerobot_lhi.recording.root import RecordingError


def _cfg(root, episodes=3, seed=0, storage="image", resume=False, **kw):
    return RecordConfig(
        mode="manual",
        episodes=episodes,
        seed=seed,
        resume=resume,
        progress=False,
        dataset=DatasetOptions(repo_id="local/test_manual", root=str(root), storage=storage),
        env=EnvOptions(image_size=32),
        noise=NoiseConfig(episode_probability=1.0, p_occurrence=0.2),
        **kw,
    )


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/test_manual", root=root, video_backend="pyav")


def _columns(root):
    import pyarrow.parquet as pq

    tables = [pq.read_table(f).to_pandas() for f in sorted(Path(root, "data").glob("*/*.parquet"))]
    import pandas as pd

    return pd.concat(tables, ignore_index=True)


@pytest.fixture(scope="module")
def manual_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "manual"
    summary = record(_cfg(root, episodes=3))
    return root, summary


def test_manual_set_loads_with_declared_features(manual_set):
    root, summary = manual_set
    ds = _load(root)
    assert ds.meta.total_episodes == 3 == summary.episodes
    assert len(ds) == summary.frames > 0
    declared = F.dataset_features(32, reference_images=True, use_videos=False)
    assert set(declared) <= set(ds.features)
    for k, ft in declared.items():
        assert tuple(ds.features[k]["shape"]) == tuple(ft["shape"]), k
        assert ds.features[k]["dtype"] == ft["dtype"], k
    item = ds[len(ds) - 1]
    assert item["observation.images.left"].shape == (3, 32, 32)
    assert item["task"] == F.TASK
    assert ds.meta.fps == 20


def test_manual_labels_clean_and_executed_is_rotated(manual_set):
    root, _ = manual_set
    df = _columns(root)
    action = np.stack(df[F.ACTION].to_numpy())
    executed = np.stack(df[F.EXECUTED_ACTION].to_numpy())
    angles = np.stack(df[F.NOISE_ANGLES].to_numpy())
    noisy = np.abs(angles).sum(1) > 0
    assert noisy.any() and (~noisy).any()
    np.testing.assert_allclose(executed[~noisy], action[~noisy], atol=1e-5)  # no noise → executed = label
    for a, e, (al, be) in zip(action[noisy], executed[noisy], angles[noisy], strict=True):
        np.testing.assert_allclose(e, np.clip(rotation_matrix(al, be) @ a, -20, 20), atol=1e-3)
    assert not df[F.INTERVENTION].any() and (df[F.INTERVENTION_LABEL] == 0).all()
    assert (df[F.RECOVERY_STEPS] == 0).all()
    assert np.all(np.stack(df[F.POLICY_ACTION].to_numpy()) == 0)
    # next.done exactly on each episode's last frame; success only there
    last = df.groupby("episode_index")["frame_index"].transform("max") == df["frame_index"]
    assert (df[F.DONE] == last).all()
    assert not (df[F.SUCCESS] & ~last).any()


def test_same_seed_same_episode(tmp_path, manual_set):
    root, _ = manual_set
    again = tmp_path / "again"
    record(_cfg(again, episodes=1, seed=0))
    a, b = _columns(root), _columns(again)
    a = a[a["episode_index"] == 0]
    assert len(a) == len(b)
    for k in (F.ACTION, F.EXECUTED_ACTION, F.NOISE_ANGLES, F.STATE):
        np.testing.assert_array_equal(np.stack(a[k].to_numpy()), np.stack(b[k].to_numpy()))
    assert [x["bytes"] for x in a["observation.images.left"]] == [
        x["bytes"] for x in b["observation.images.left"]
    ]


def _tree_digest(root):
    h = hashlib.sha256()
    for p in sorted(Path(root).rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode() + p.read_bytes())
    return h.hexdigest()


def test_existing_root_without_resume_is_refused_untouched(manual_set):
    root, _ = manual_set
    before = _tree_digest(root)
    with pytest.raises(RecordingError, match="already exists.*--resume"):
        record(_cfg(root, episodes=1))
    assert _tree_digest(root) == before


def test_resume_with_other_schema_is_refused_untouched(manual_set):
    root, _ = manual_set
    before = _tree_digest(root)
    cfg = _cfg(root, episodes=1, resume=True)
    cfg.env.image_size = 48
    with pytest.raises(RecordingError, match="different schema.*observation.images.left"):
        record(cfg)
    assert _tree_digest(root) == before


def test_resume_appends_and_continues_seeds(tmp_path):
    root = tmp_path / "resume"
    record(_cfg(root, episodes=1, seed=7))
    s = record(_cfg(root, episodes=1, seed=7, resume=True))
    assert s.dataset_episodes == 2
    ds = _load(root)
    assert ds.meta.total_episodes == 2 and len(ds) == s.dataset_frames
    df = _columns(root)
    assert sorted(df["episode_index"].unique()) == [0, 1]
    assert (df["index"].to_numpy() == np.arange(len(df))).all()
    a0 = np.stack(df[df.episode_index == 0][F.STATE].to_numpy())
    a1 = np.stack(df[df.episode_index == 1][F.STATE].to_numpy())
    assert a0.shape != a1.shape or not np.array_equal(a0, a1)  # episode 1 used seed 8, not seed 7 again
    assert len(list((root / "data").glob("*/*.parquet"))) == 2  # one committed file per episode
    runs = json.loads((root / "meta" / "lhi_recording.json").read_text())
    assert len(runs) == 2


def test_resume_a_dataset_written_by_plain_lerobot(tmp_path):
    """A dataset with LeRobot's default file sizes: appending two episodes must not overwrite anything."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "plain"
    feats = F.dataset_features(32, reference_images=True, use_videos=False)
    ds = LeRobotDataset.create("local/test_manual", fps=20, features=feats, root=root, use_videos=False)
    for _ in range(5):
        ds.add_frame(
            {
                **{
                    k: (
                        np.zeros(ft["shape"], np.uint8)
                        if ft["dtype"] == "image"
                        else np.zeros(ft["shape"], ft["dtype"])
                    )
                    for k, ft in feats.items()
                },
                "task": F.TASK,
            }
        )
    ds.save_episode()
    ds.finalize()
    s = record(_cfg(root, episodes=2, resume=True))
    d = _load(root)
    assert d.meta.total_episodes == 3 and len(d) == 5 + s.frames == d.meta.total_frames
    df = _columns(root)
    assert sorted(df["episode_index"].unique()) == [0, 1, 2] and len(df) == len(d)


def test_fast_image_stats_match_lerobots(tmp_path):
    from lerobot.datasets import compute_stats
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    orig = compute_stats.auto_downsample_height_width
    stats = {}
    for fast in (True, False):
        cfg = _cfg(tmp_path / str(fast), episodes=1, storage="video")
        cfg.env = EnvOptions(image_size=128, reference_images=False)
        cfg.dataset.fast_image_stats = fast
        record(cfg)
        assert compute_stats.auto_downsample_height_width is orig  # the patch is scoped to the recording
        stats[fast] = LeRobotDatasetMetadata("local/test_manual", root=tmp_path / str(fast)).stats
    for cam in ("observation.images.left", "observation.images.right"):
        for k, tol in (("mean", 0.01), ("std", 0.01), ("q50", 0.03), ("q01", 0.12), ("q99", 0.12)):
            np.testing.assert_allclose(
                stats[True][cam][k], stats[False][cam][k], atol=tol, err_msg=f"{cam} {k}"
            )


def test_summary_names_failures_by_their_value():
    from lerobot_lhi.contract import Failure
    from lerobot_lhi.recording.episode import EpisodeResult
    from lerobot_lhi.recording.record import Summary

    s = Summary(mode="manual", root="x")
    s.add(EpisodeResult(seed=0, frames=3, failure=Failure.TIMEOUT))
    assert s.failures == {"timeout": 1} and "failures {'timeout': 1}" in s.text()
