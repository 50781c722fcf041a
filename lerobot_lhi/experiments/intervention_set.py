"""LeRobot's own human-in-the-loop route on the LHI set: the training set of HG-DAgger.

A LeRobot user with intervention data (``lerobot-rollout --strategy.type=dagger``, or our LHI recordings, which keep
the same ``intervention`` column) trains a peer on the manual demonstrations plus the frames where the human drove.
This builds that set with LeRobot's own dataset tools:

1. the intervention segments of the LHI set (each maximal run of frames with ``observation.intervention == 1`` in an
   episode) become the episodes of a derived set (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode``);
2. the manual set is cut to the same features (``dataset_tools.modify_features``);
3. the two are aggregated (``dataset_tools.merge_datasets``): the manual episodes keep their indices 0..n-1 and the
   segments follow in order, so one ``--dataset.episodes`` list picks a training or validation split of each.

Only the features the peer reads travel: the cameras, ``observation.state`` and ``action`` (the operator's command,
the only label an HG-DAgger learner has). The autonomous frames of the LHI set are left out: their label is the
weak policy's own action, which is what HG-DAgger discards. ``segments.json`` beside the derived set records where
each of its episodes came from.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np

from lerobot_lhi.contract import ACTION, IMAGE_PREFIX, INTERVENTION_LABEL, STATE

log = logging.getLogger(__name__)


def peer_keys(features: dict) -> list[str]:
    """The features a LeRobot peer reads of our schema: every camera, the tip position and the action."""
    return [k for k in features if k.startswith(IMAGE_PREFIX)] + [STATE, ACTION]


def intervention_segments(
    labels: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray
) -> list[dict]:
    """Maximal runs of consecutive frames with label 1 within one episode: ``{"episode", "start", "stop"}``
    (frame indices, ``stop`` exclusive), in the order the frames come."""
    on = np.asarray(labels).reshape(-1) > 0.5
    ep, fr = np.asarray(episode_index).reshape(-1), np.asarray(frame_index).reshape(-1)
    segments: list[dict] = []
    for i in np.flatnonzero(on):
        last = segments[-1] if segments else None
        if last and last["episode"] == int(ep[i]) and last["stop"] == int(fr[i]):
            last["stop"] += 1
        else:
            segments.append({"episode": int(ep[i]), "start": int(fr[i]), "stop": int(fr[i]) + 1})
    return segments


def build_intervention_set(
    lhi_root: str | Path, lhi_repo_id: str, episodes: list[int], root: str | Path, repo_id: str
) -> tuple[object | None, list[dict]]:
    """The intervention segments of ``episodes`` of the LHI set as a dataset of their own under ``root``, one
    episode per segment, with only :func:`peer_keys`. Returns the dataset (None when there is no intervention
    frame) and the segments (written to ``root/segments.json``)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = LeRobotDataset(lhi_repo_id, root=lhi_root, episodes=list(episodes), video_backend="pyav")
    table = src.hf_dataset.data  # the selected episodes' rows, read without decoding a frame
    cols = {
        k: np.asarray(table.column(k).to_pylist())
        for k in (INTERVENTION_LABEL, "episode_index", "frame_index")
    }
    segments = intervention_segments(cols[INTERVENTION_LABEL], cols["episode_index"], cols["frame_index"])
    root = Path(root)
    if root.exists():
        shutil.rmtree(root)
    if not segments:
        return None, segments
    keys = peer_keys(src.meta.features)
    visual = [k for k in keys if src.meta.features[k]["dtype"] in ("image", "video")]
    out = LeRobotDataset.create(
        repo_id=repo_id,
        fps=src.meta.fps,
        root=root,
        robot_type=src.meta.robot_type,
        features={k: src.meta.features[k] for k in keys},
        use_videos=any(src.meta.features[k]["dtype"] == "video" for k in visual),
        image_writer_threads=2,
    )
    # row of each (episode, frame) in the source's filtered table
    row = {
        (int(e), int(f)): i
        for i, (e, f) in enumerate(zip(cols["episode_index"], cols["frame_index"], strict=True))
    }
    for seg in segments:
        for f in range(seg["start"], seg["stop"]):
            item = src[row[(seg["episode"], f)]]
            frame = {k: item[k].numpy() for k in keys if k not in visual}
            # CHW float in [0, 1] back to the HWC uint8 the recorder wrote (exact: the reader divided by 255)
            frame |= {k: (item[k] * 255).round().to(torch.uint8).permute(1, 2, 0).numpy() for k in visual}
            out.add_frame({**frame, "task": item["task"]})
        out.save_episode()
    out.finalize()
    (root / "segments.json").write_text(json.dumps(segments, indent=1))
    return out, segments


def build_hg_set(
    manual_root: str | Path,
    manual_repo_id: str,
    lhi_root: str | Path,
    lhi_repo_id: str,
    lhi_episodes: list[int],
    root: str | Path,
    repo_id: str,
) -> dict:
    """The manual set plus the intervention segments of ``lhi_episodes``, aggregated under ``root``.

    Returns ``{"manual_episodes": n, "segments": [...]}``: episode ``n + i`` of the result is segment ``i``.
    The two parts are built beside ``root`` (``<root>.parts/``) and removed once aggregated."""
    from lerobot.datasets.dataset_tools import merge_datasets, modify_features
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import DEFAULT_FEATURES

    root, parts = Path(root), Path(f"{root}.parts")
    for p in (root, parts):
        if p.exists():
            shutil.rmtree(p)
    segs_ds, segments = build_intervention_set(
        lhi_root, lhi_repo_id, lhi_episodes, parts / "interventions", f"{repo_id}_interventions"
    )
    manual = LeRobotDataset(manual_repo_id, root=manual_root, video_backend="pyav")
    keep = set(peer_keys(manual.meta.features))
    drop = [k for k, ft in manual.meta.features.items() if k not in keep and k not in DEFAULT_FEATURES]
    manual = modify_features(
        manual, remove_features=drop, output_dir=parts / "manual", repo_id=f"{repo_id}_manual"
    )
    if segs_ds is None:
        log.warning(
            "the LHI episodes %s hold no intervention frame: the HG set is the manual set alone", lhi_episodes
        )
        shutil.move(str(parts / "manual"), root)
    else:
        merge_datasets([manual, segs_ds], output_repo_id=repo_id, output_dir=root)
        shutil.copy(parts / "interventions" / "segments.json", root / "segments.json")
    shutil.rmtree(parts)
    info = {"manual_episodes": manual.meta.total_episodes, "segments": segments}
    (root / "hg_set.json").write_text(json.dumps(info, indent=1))
    return info
