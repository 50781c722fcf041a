"""LHI recording (Algorithm 2) with a tiny untrained ACT as the weak model: both label classes, recovery steps,
both failure patterns, the weak-policy input check."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.labels import recovery_steps_per_episode
from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, PolicyOptions, RecordConfig, record
from lerobot_lhi.recording.root import RecordingError

SIZE = 32


def _columns(root):
    import pyarrow.parquet as pq

    return pd.concat(
        [pq.read_table(f).to_pandas() for f in sorted(Path(root, "data").glob("*/*.parquet"))],
        ignore_index=True,
    )


@pytest.fixture(scope="module")
def weak_act(tmp_path_factory):
    """A tiny manual set (for normalisation stats) and an untrained ACT saved with its processors."""
    from act_fixtures import save_untrained_act
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    base = tmp_path_factory.mktemp("lhi")
    record(
        RecordConfig(
            mode="manual",
            episodes=1,
            progress=False,
            env=EnvOptions(image_size=SIZE),
            dataset=DatasetOptions(repo_id="local/m", root=str(base / "manual"), storage="image"),
        )
    )
    stats = LeRobotDatasetMetadata("local/m", root=base / "manual").stats
    return save_untrained_act(base / "act", SIZE, stats=stats), base


@pytest.fixture(scope="module")
def lhi_set(weak_act):
    act, base = weak_act
    root = base / "lhi"
    cfg = RecordConfig(
        mode="lhi",
        episodes=3,
        seed=0,
        progress=False,
        policy=PolicyOptions(path=str(act)),
        env=EnvOptions(image_size=SIZE, max_episode_steps=120),
        dataset=DatasetOptions(repo_id="local/lhi", root=str(root), storage="video"),
    )
    return root, record(cfg)


def test_lhi_set_loads_with_both_label_classes(lhi_set):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, summary = lhi_set
    ds = LeRobotDataset("local/lhi", root=root, video_backend="pyav")
    assert ds.meta.total_episodes == 3 and len(ds) == summary.frames
    for k, ft in F.dataset_features(SIZE, True, use_videos=True).items():
        assert ds.features[k]["dtype"] == ft["dtype"] and tuple(ds.features[k]["shape"]) == tuple(
            ft["shape"]
        ), k
    df = _columns(root)
    c = df[F.INTERVENTION].to_numpy().astype(bool)
    assert c.any() and (~c).any()  # both label classes
    np.testing.assert_array_equal(df[F.INTERVENTION_LABEL].to_numpy(), c.astype(np.float32))
    assert summary.interventions > 0 and summary.intervention_frames == int(c.sum())
    # recovery steps = steps remaining in each intervention segment, per episode
    np.testing.assert_array_equal(
        df[F.RECOVERY_STEPS].to_numpy(), recovery_steps_per_episode(c, df["episode_index"].to_numpy())
    )
    # executed = operator's command while pressed, the weak policy's action otherwise
    act = np.stack(df[F.ACTION].to_numpy())
    exe = np.stack(df[F.EXECUTED_ACTION].to_numpy())
    pol = np.stack(df[F.POLICY_ACTION].to_numpy())
    np.testing.assert_allclose(exe[c], act[c])
    np.testing.assert_allclose(exe[~c], pol[~c])
    assert np.abs(pol).sum() > 0
    assert np.all(np.stack(df[F.NOISE_ANGLES].to_numpy()) == 0)
    # a recovery frame reaches the policy through the dataset as observation.* columns
    i = int(np.flatnonzero(c)[0])
    item = ds[i]
    assert float(item[F.INTERVENTION_LABEL]) == 1.0 and float(item[F.RECOVERY_STEPS]) >= 1.0


def test_lhi_weak_policy_makes_both_failure_patterns(lhi_set):
    _, summary = lhi_set
    assert summary.episodes_outside_hole > 0, summary.text()
    assert summary.episodes_wire_bent > 0, summary.text()
    assert [e["episode_index"] for e in summary.per_episode] == [0, 1, 2]
    assert sum(e["interventions"] for e in summary.per_episode) == summary.interventions
    assert all(e["trigger"] == "failure" for e in summary.per_episode)


def test_weak_policy_with_wrong_inputs_is_refused(weak_act, tmp_path):
    from act_fixtures import save_untrained_act

    bad = save_untrained_act(tmp_path / "act48", 48)
    root = tmp_path / "never"
    cfg = RecordConfig(
        mode="lhi",
        episodes=1,
        progress=False,
        policy=PolicyOptions(path=str(bad)),
        env=EnvOptions(image_size=SIZE),
        dataset=DatasetOptions(repo_id="local/x", root=str(root)),
    )
    with pytest.raises(
        RecordingError, match=r"do not match the scene.*observation\.images\.left expects shape \(3, 48, 48\)"
    ):
        record(cfg)
    assert not root.exists()
    with pytest.raises(RecordingError, match="no config.json"):
        record(
            RecordConfig(
                mode="lhi",
                episodes=1,
                progress=False,
                policy=PolicyOptions(path=str(tmp_path)),
                dataset=DatasetOptions(repo_id="local/x", root=str(root)),
            )
        )
    assert not root.exists()


def test_labels_survive_lerobot_preprocessor_fresh_and_pretrained(lhi_set, weak_act):
    """The observation.* label columns (docs/DESIGN.md) pass lerobot-train's preprocessor, both when it is
    built fresh (a new run) and when it is loaded from a checkpoint (--policy.path / --resume)."""
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies import make_pre_post_processors

    root, _ = lhi_set
    act, _ = weak_act
    ds = LeRobotDataset("local/lhi", root=root, video_backend="pyav")
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False)))
    cfg = PreTrainedConfig.from_pretrained(act)
    fresh, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    loaded, _ = make_pre_post_processors(cfg, pretrained_path=str(act))
    for pre in (fresh, loaded):
        out = pre(dict(batch))
        for key in (
            F.INTERVENTION_LABEL,
            F.RECOVERY_STEPS,
            F.POLICY_ACTION,
            F.EXECUTED_ACTION,
            F.NOISE_ANGLES,
        ):
            assert key in out, key
            torch.testing.assert_close(out[key].cpu(), batch[key])


def test_lhi_same_seed_same_episode(lhi_set, weak_act):
    """Re-running dataset episode 0 (seed 0) gives the same frames, labels and executed actions."""
    from lerobot_lhi.recording.episode import record_episode
    from lerobot_lhi.recording.sources import EnvSource

    root, _ = lhi_set
    act, _ = weak_act
    cfg = RecordConfig(
        mode="lhi",
        policy=PolicyOptions(path=str(act)),
        env=EnvOptions(image_size=SIZE, max_episode_steps=120),
    )

    class Tap:  # a recorder stand-in that keeps the frames
        def __init__(self):
            self.frames = []

        def add_frame(self, f):
            self.frames.append(f)

        def set_episode_column(self, k, v):
            pass

        def save_episode(self):
            pass

    tap = Tap()
    source, algorithm = EnvSource(cfg), cfg.algorithm(cfg)
    algorithm.load(source)
    operator = source.open()  # the oracle watching with --lhi_trigger=failure
    r = record_episode(source, operator, algorithm, tap, seed=0)
    source.close()
    df = _columns(root)
    ep0 = df[df.episode_index == 0]
    assert r.frames == len(ep0)
    np.testing.assert_array_equal(
        np.stack([f[F.EXECUTED_ACTION] for f in tap.frames]), np.stack(ep0[F.EXECUTED_ACTION].to_numpy())
    )
    np.testing.assert_array_equal(
        [bool(f[F.INTERVENTION][0]) for f in tap.frames], ep0[F.INTERVENTION].to_numpy()
    )
