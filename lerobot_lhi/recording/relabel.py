"""`lerobot-lhi label`: a dataset recorded with LeRobot's DAgger (``lerobot-rollout --strategy.type=dagger``) made
trainable by stage 2 (``--policy.stage=recovery``).

    lerobot-lhi label --root=data/rollout_dagger                              # in place
    lerobot-lhi label --root=data/rollout_dagger --output_root=data/dagger_lhi

LeRobot's DAgger writes one bool column, ``intervention`` (True on the operator's correction frames), beside its
``action`` (the policy's action on autonomous frames, the teleoperator's on corrections). From it this adds the
label columns of our schema (``recording/features.py``), per frame:

========================================  =====================================================================
``observation.intervention``              c_t = intervention as float32 (the recovery classifier's label)
``observation.recovery_steps``            n, n-1, ..., 1 over each intervention segment of n frames, 0 outside
                                          (``recording/labels.py``, computed per episode)
``observation.policy_action``             ``action`` on autonomous frames (the policy's); zeros on corrections,
                                          where the policy was paused and no policy action exists
``observation.executed_action``           ``action`` (what LeRobot sent to the robot in either phase)
``observation.noise_angles``              zeros (no injected noise)
``next.done``                             True on the last frame of each episode (when the source lacks it)
========================================  =====================================================================

With LeRobot's corrections-only DAgger (its default) every frame is a correction: each episode is one
intervention segment. Per-episode and dataset statistics of the new columns are written as LeRobot's recorder
writes them. The result is built beside the target by LeRobot's own ``dataset_tools.add_features``, checked by
loading it, and only then moved into place: on any failure, Ctrl-C or kill the source is untouched and nothing is
left behind (a kill -9 leaves the hidden copy, which the next run removes). It holds the source's lock meanwhile,
so it never labels a dataset a recorder is writing.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

import draccus
import numpy as np

from lerobot_lhi.errors import UserError, read_json, run_main
from lerobot_lhi.interrupts import raise_on_sigterm
from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.labels import intervention_segments, recovery_steps_per_episode
from lerobot_lhi.recording.root import RootLock

logger = logging.getLogger(__name__)

_META_OWN = {"info.json", "stats.json", "tasks.parquet", "episodes"}  # written by add_features itself


class LabelError(UserError):
    """A dataset that cannot be labelled (not DAgger data, already labelled, ...). Nothing was changed."""


@dataclass
class LabelConfig:
    # The LeRobot dataset recorded by lerobot-rollout --strategy.type=dagger (its local folder).
    root: str = ""
    # Write the labelled dataset here (must not exist); default: replace --root in place.
    output_root: str | None = None
    # Dataset id recorded in the result; default: local/<folder name>.
    repo_id: str | None = None


@dataclass
class LabelSummary:
    root: str
    episodes: int
    frames: int
    intervention_frames: int
    segments: int
    policy_action_frames: int

    def text(self) -> str:
        return (
            f"labelled {self.root}: {self.episodes} episodes, {self.frames} frames, {self.segments} intervention "
            f"segments, {self.intervention_frames} recovery frames ({self.intervention_frames / max(1, self.frames):.1%}), "
            f"policy action on {self.policy_action_frames} frames"
        )


def _check_source(root: Path) -> dict:
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        raise LabelError(f"--root={root} is not a LeRobot dataset (no meta/info.json)")
    info = read_json(
        info_path, f"--root={root}: meta/info.json", fix="restore it from a copy (nothing was changed)"
    )
    feats = info.get("features") if isinstance(info, dict) else None
    if not isinstance(feats, dict):
        raise LabelError(f"--root={root}: meta/info.json is not a LeRobot info file (no 'features')")
    if F.INTERVENTION not in feats:
        raise LabelError(
            f"--root={root} has no '{F.INTERVENTION}' column: record it with "
            "lerobot-rollout --strategy.type=dagger (LeRobot's DAgger writes it)"
        )
    if feats[F.INTERVENTION]["dtype"] != "bool":
        raise LabelError(
            f"--root={root}: '{F.INTERVENTION}' is {feats[F.INTERVENTION]['dtype']}, expected bool"
        )
    if F.ACTION not in feats:
        raise LabelError(f"--root={root} has no '{F.ACTION}' column")
    done = [k for k in (F.INTERVENTION_LABEL, F.RECOVERY_STEPS) if k in feats]
    if done:
        raise LabelError(f"--root={root} already has {done}: it is labelled already (nothing was changed)")
    return feats


def _frame_table(root: Path):
    """The per-frame columns the labels need, in the order LeRobot's ``add_features`` walks the data files."""
    import pandas as pd

    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise LabelError(f"--root={root}: no data parquet files")
    df = pd.concat(
        [pd.read_parquet(p, columns=["index", "episode_index", F.ACTION, F.INTERVENTION]) for p in files],
        ignore_index=True,
    )
    if not np.all(np.diff(df["index"].to_numpy()) == 1):
        raise LabelError(f"--root={root}: frames are not stored in index order; cannot align the labels")
    return df


def label_columns(intervention, episode_index, action, source_features: dict) -> dict:
    """``{key: (values (N, ...), feature)}`` of the label columns for the flat per-frame arrays (module docstring)."""
    c = np.asarray(intervention).reshape(-1).astype(bool)
    ep = np.asarray(episode_index).reshape(-1)
    action = np.asarray(action, dtype=np.float32).reshape(len(c), -1)
    names = source_features[F.ACTION].get("names")
    vec = {"dtype": "float32", "shape": (action.shape[1],), "names": names}
    cols = {
        F.INTERVENTION_LABEL: (
            c.astype(np.float32).reshape(-1, 1),
            {"dtype": "float32", "shape": (1,), "names": None},
        ),
        F.RECOVERY_STEPS: (
            recovery_steps_per_episode(c, ep).reshape(-1, 1),
            {"dtype": "float32", "shape": (1,), "names": None},
        ),
        F.POLICY_ACTION: (np.where(c[:, None], 0.0, action).astype(np.float32), dict(vec)),
        F.EXECUTED_ACTION: (action.copy(), dict(vec)),
        F.NOISE_ANGLES: (
            np.zeros((len(c), 2), np.float32),
            {"dtype": "float32", "shape": (2,), "names": ["alpha", "beta"]},
        ),
    }
    if F.DONE not in source_features:
        last = np.r_[ep[1:] != ep[:-1], True]
        cols[F.DONE] = (last.reshape(-1, 1), {"dtype": "bool", "shape": (1,), "names": None})
    return {k: v for k, v in cols.items() if k not in source_features}


def _write_stats(root: Path, cols: dict, episode_index: np.ndarray) -> None:
    """Per-episode stats into meta/episodes (``stats/<key>/<stat>``) and their aggregate into meta/stats.json."""
    import pandas as pd
    from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats
    from lerobot.datasets.io_utils import load_stats, write_stats

    feats = {k: ft for k, (_, ft) in cols.items()}
    per_ep = {}
    for e in np.unique(episode_index):
        sel = episode_index == e
        per_ep[int(e)] = compute_episode_stats({k: v[sel] for k, (v, _) in cols.items()}, feats)
    for path in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        df = pd.read_parquet(path)
        for key in cols:
            for stat in per_ep[int(df["episode_index"].iloc[0])][key]:
                dtype = np.int64 if stat == "count" else np.float64  # one dtype per column, as LeRobot writes
                df[f"stats/{key}/{stat}"] = [
                    np.asarray(per_ep[int(e)][key][stat], dtype) for e in df["episode_index"]
                ]
        df.to_parquet(path, index=False)
    stats = load_stats(root) or {}
    stats.update(aggregate_stats(list(per_ep.values())))
    write_stats(stats, root)


def _build(src: Path, tmp: Path, repo_id: str) -> LabelSummary:
    from lerobot.datasets.dataset_tools import add_features
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = _check_source(src)
    df = _frame_table(src)
    ep = df["episode_index"].to_numpy()
    cols = label_columns(df[F.INTERVENTION].to_numpy(), ep, np.stack(df[F.ACTION].to_numpy()), feats)
    source = LeRobotDataset(repo_id, root=src, video_backend="pyav")
    if source.meta.total_frames != len(df):
        raise LabelError(
            f"--root={src}: info.json counts {source.meta.total_frames} frames, the data files hold {len(df)}"
        )
    add_features(source, {k: (v, ft) for k, (v, ft) in cols.items()}, output_dir=tmp, repo_id=repo_id)
    _write_stats(tmp, cols, ep)
    # our recording metadata, a card, ...: everything add_features does not write
    for p in (src / "meta").iterdir():
        if p.name not in _META_OWN and not (tmp / "meta" / p.name).exists():
            (shutil.copytree if p.is_dir() else shutil.copy2)(p, tmp / "meta" / p.name)
    # the check: it loads, frame for frame, with the labels
    out = LeRobotDataset(repo_id, root=tmp, video_backend="pyav")
    if out.meta.total_frames != len(df) or out.meta.total_episodes != source.meta.total_episodes:
        raise LabelError(
            f"labelled copy has {out.meta.total_episodes} episodes / {out.meta.total_frames} frames, "
            f"the source {source.meta.total_episodes} / {len(df)}"
        )
    missing = [k for k in cols if k not in out.meta.features or k not in out.meta.stats]
    if missing:
        raise LabelError(f"labelled copy lacks {missing}")
    c = cols[F.INTERVENTION_LABEL][0].reshape(-1) > 0.5
    stored = np.asarray(out.hf_dataset[F.INTERVENTION_LABEL], dtype=np.float32).reshape(-1)
    if not np.array_equal(stored > 0.5, c):
        raise LabelError(
            "labelled copy: observation.intervention does not match the source's intervention column"
        )
    segments = sum(len(intervention_segments(c[ep == e])) for e in np.unique(ep))
    return LabelSummary(
        root="",
        episodes=int(out.meta.total_episodes),
        frames=len(df),
        intervention_frames=int(c.sum()),
        segments=segments,
        policy_action_frames=int((~c).sum()),
    )


def label(cfg: LabelConfig) -> LabelSummary:
    """Label ``cfg.root`` into ``cfg.output_root`` (or in place); raises :class:`LabelError` with nothing changed."""
    if not cfg.root:
        raise LabelError("--root=<the DAgger dataset folder> is required")
    src = Path(cfg.root).resolve()
    target = Path(cfg.output_root).resolve() if cfg.output_root else src
    if cfg.output_root and target.exists():
        raise LabelError(f"--output_root={target} already exists (nothing was changed)")
    _check_source(src)  # fail before creating anything
    repo_id = cfg.repo_id or f"local/{target.name}"
    tmp = target.parent / f".{target.name}.lhi_label_tmp"
    shutil.rmtree(tmp, ignore_errors=True)  # left by a killed earlier run of ours
    target.parent.mkdir(parents=True, exist_ok=True)
    lock = RootLock(src, "--root")
    prev_term = raise_on_sigterm()  # a kill removes the copy like Ctrl-C does
    try:
        summary = _build(src, tmp, repo_id)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        lock.release()
        raise
    finally:
        if prev_term is not None:
            signal.signal(signal.SIGTERM, prev_term)
    if target == src:  # swap: both renames are atomic; the source comes back if the second fails
        old = src.parent / f".{src.name}.lhi_label_old"
        shutil.rmtree(old, ignore_errors=True)
        os.rename(src, old)
        try:
            os.rename(tmp, src)
        except BaseException:
            os.rename(old, src)
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, target)
    lock.release()
    summary.root = str(target)
    return summary


def main(argv: list[str] | None = None) -> LabelSummary:
    """``lerobot-lhi label``: prints its summary line; LeRobot's own progress logs only as warnings."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    # add_features opens its output without a video backend: LeRobot then probes torchcodec (which does not load
    # here) and logs each failed attempt's traceback; every dataset this command reads is opened with pyav
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    os.environ.setdefault("TQDM_DISABLE", "1")  # add_features' per-file progress bars
    import datasets

    datasets.disable_progress_bars()
    cfg = draccus.parse(
        LabelConfig, args=sys.argv[1:] if argv is None else list(argv), prog="lerobot-lhi label"
    )
    summary = label(cfg)
    print(summary.text())
    return summary


if __name__ == "__main__":
    run_main("lerobot-lhi label", main, sys.argv[1:])
