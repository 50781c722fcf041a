"""The HG-DAgger peer's training set: the manual set plus exactly the LHI set's intervention frames, nothing else."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from policy_fixtures import make_dataset  # noqa: E402

from lerobot_lhi.experiments.intervention_set import build_hg_set, intervention_segments  # noqa: E402

PEER_KEYS = {"observation.images.left", "observation.images.right", "observation.state", "action"}


def test_segments_are_maximal_runs_within_one_episode():
    labels = [0, 1, 1, 0, 1, 1, 1, 0, 0, 1]
    # the run at frames 4-6 crosses an episode boundary: two segments
    episode = [0, 0, 0, 0, 0, 1, 1, 1, 2, 2]
    frame = [0, 1, 2, 3, 4, 0, 1, 2, 0, 1]
    assert intervention_segments(np.array(labels, float)[:, None], np.array(episode), np.array(frame)) == [
        {"episode": 0, "start": 1, "stop": 3},
        {"episode": 0, "start": 4, "stop": 5},
        {"episode": 1, "start": 0, "stop": 2},
        {"episode": 2, "start": 1, "stop": 2},
    ]
    assert intervention_segments(np.zeros(3), np.zeros(3), np.arange(3)) == []


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hg_set")
    manual = make_dataset(tmp / "manual", n_episodes=3, ep_len=6, image_size=16, seed=0, repo_id="local/m")
    lhi = make_dataset(
        tmp / "lhi", n_episodes=4, ep_len=9, image_size=16, lhi=True, seed=1, repo_id="local/l"
    )
    return tmp, manual, lhi


def _rows(ds, episodes=None):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    d = LeRobotDataset(ds.repo_id, root=ds.root, episodes=episodes)
    return [d[i] for i in range(len(d))]


def test_the_hg_set_holds_the_manual_set_and_exactly_the_intervention_frames(sets):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    tmp, manual, lhi = sets
    chosen = [0, 1, 3]  # episode 2 stands for the LHI test split: none of its frames may enter
    info = build_hg_set(manual.root, manual.repo_id, lhi.root, lhi.repo_id, chosen, tmp / "hg", "local/hg")
    hg = LeRobotDataset("local/hg", root=tmp / "hg")
    # counted from the LHI set itself, frame by frame
    wanted = [r for r in _rows(lhi, chosen) if r["observation.intervention"].item() == 1.0]
    assert 0 < len(wanted) < sum(1 for _ in _rows(lhi, chosen))
    assert info["manual_episodes"] == 3
    assert hg.meta.total_frames == manual.meta.total_frames + len(wanted)
    assert hg.meta.total_episodes == 3 + len(info["segments"])
    assert {s["episode"] for s in info["segments"]} <= set(chosen)
    # only what the peer reads
    assert {
        k
        for k in hg.meta.features
        if k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")
    } == PEER_KEYS
    got = [hg[i] for i in range(len(hg))]
    # the manual set, unchanged, first
    for mine, theirs in zip(got[: manual.meta.total_frames], _rows(manual), strict=True):
        assert all(torch.equal(mine[k], theirs[k]) for k in PEER_KEYS)
    segment_frames = got[manual.meta.total_frames :]
    # the same frames, pixel for pixel, in order
    for mine, theirs in zip(segment_frames, wanted, strict=True):
        assert all(torch.equal(mine[k], theirs[k]) for k in PEER_KEYS)
    # the fixture's pull-back: operator frames only
    assert all(r["action"][0].item() < 0 for r in segment_frames)
    assert [int(r["episode_index"]) - 3 for r in segment_frames] == [
        i for i, s in enumerate(info["segments"]) for _ in range(s["stop"] - s["start"])
    ]
    assert json.loads((tmp / "hg" / "hg_set.json").read_text()) == info


def test_without_interventions_the_hg_set_is_the_manual_set(sets):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    tmp, manual, _ = sets
    info = build_hg_set(
        manual.root, manual.repo_id, manual.root, manual.repo_id, [0, 1], tmp / "hg0", "local/hg0"
    )
    assert info["segments"] == [] and LeRobotDataset("local/hg0", root=tmp / "hg0").meta.total_frames == 18
    assert not (tmp / "hg0.parts").exists()
