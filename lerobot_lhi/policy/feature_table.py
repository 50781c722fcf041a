"""Stage 2's feature table: the frozen extractor's feature f_t of every training frame, looked up by frame index.

Stage 2 freezes the extractor, so a frame's f_t never changes: computed once, every training step becomes a table
lookup, and the LSTM classifier's T-frame windows are gathered by the batch's ``index`` (the data loader then reads
single frames instead of decoding T-frame windows).

    table = FeatureTable.build(encode, frame_batches(dataset, image_keys, label_key, batch_size), label_key)
    seq, valid = table.window(batch["index"], length=T)      # (B, T, D), (B, T)

The policy makes its table through one named step, :func:`build_feature_table` (the training dataset opened here,
not in the policy), and checks the table's first rows against its live extractor (:func:`check_table`).

Under data-parallel training every process needs the whole table (its batches index any frame); each encodes
one contiguous share of the frames (``frame_batches(..., shard=(rank, n))``) and ``build(..., gather=True)``
assembles the processes' rows, so the table costs 1/n of the frames per process instead of all of them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator

import torch
from torch import Tensor

from .configuration_lhi import INTERVENTION
from .heads import window_valid_mask
from .parallel import gather_over_ranks, world

logger = logging.getLogger(__name__)


def open_dataset(meta, video_backend: str):
    """The LeRobotDataset that ``meta`` (the training dataset's metadata, as lerobot-train hands the policy)
    describes, without image transforms: the table holds the frames as recorded."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(meta.repo_id, root=meta.root, video_backend=video_backend)


def frame_batches(
    dataset, image_keys: tuple[str, ...], label_key: str, batch_size: int, shard: tuple[int, int] = (0, 1)
) -> Iterator[dict]:
    """Single-frame batches of ``image_keys`` + ``index``, ``episode_index`` and ``label_key``, in dataset order;
    ``shard=(i, n)``: only the i-th of n contiguous shares of the frames.

    Image (PNG-in-parquet) datasets are read straight from their table, decoding only these cameras (measured ~4x
    faster than ``LeRobotDataset.__getitem__`` with 4 cameras); video datasets go through a DataLoader.
    """
    from lerobot.datasets.io_utils import hf_transform_to_torch

    i, n = shard
    lo, hi = len(dataset) * i // n, len(dataset) * (i + 1) // n
    feats = dataset.meta.features
    if not hasattr(dataset, "select_columns") or any(feats[k]["dtype"] != "image" for k in image_keys):
        part = dataset if (lo, hi) == (0, len(dataset)) else torch.utils.data.Subset(dataset, range(lo, hi))
        yield from torch.utils.data.DataLoader(part, batch_size=batch_size, shuffle=False, num_workers=0)
        return
    table = dataset.select_columns([*image_keys, "index", "episode_index", label_key])
    # what LeRobotDataset applies to its own rows: PIL -> CHW [0, 1]
    table.set_transform(hf_transform_to_torch)
    for start in range(lo, hi, batch_size):
        b = table[start : min(start + batch_size, hi)]
        yield {k: torch.stack(list(v)) if isinstance(v, list) else torch.as_tensor(v) for k, v in b.items()}


def _current(x: Tensor) -> Tensor:
    """A per-frame label (B,), (B, 1) or windowed (B, T, 1) -> the current frame's value, (B,)."""
    if x.ndim == 3:
        x = x[:, -1]
    return x.reshape(x.shape[0], -1)[:, 0]


class FeatureTable:
    """Rows indexed by the dataset's absolute frame ``index``: ``feats`` (N, D), ``episode`` (N,) (-1: no such
    frame) and the intervention ``label`` (N,) that bounds the LSTM windows."""

    def __init__(self, feats: Tensor, episode: Tensor, label: Tensor):
        self.feats, self.episode, self.label = feats, episode, label

    @classmethod
    @torch.no_grad()
    def build(
        cls, encode: Callable[[dict], Tensor], batches: Iterable[dict], label_key: str, gather: bool = False
    ) -> FeatureTable:
        """``encode(batch) -> (B, D)`` features of each batch (with ``index``, ``episode_index``, ``label_key``).
        ``gather``: the rows of every data-parallel process's ``batches`` (a collective; one process: no-op)."""
        rows = [], [], [], []  # index, episode, label, feature
        for b in batches:
            for col, x in zip(
                rows,
                (
                    b["index"].long().flatten(),
                    b["episode_index"].long().flatten(),
                    _current(b[label_key]).float(),
                    encode(b).float(),
                ),
                strict=True,
            ):
                col.append(x.cpu())
        rows = [torch.cat(col) if col else None for col in rows]  # None: this process had no frame
        shares = gather_over_ranks(rows) if gather else [rows]
        idx, ep, y, f = (torch.cat([s[c] for s in shares if s[0] is not None]) for c in range(4))
        n = int(idx.max()) + 1
        table = cls(torch.zeros(n, f.shape[1]), torch.full((n,), -1, dtype=torch.long), torch.zeros(n))
        table.feats[idx], table.episode[idx], table.label[idx] = f, ep, y
        logger.info(
            "LHI stage-2 feature cache: %d frames%s",
            len(idx),
            f" (encoded over {len(shares)} processes)" if len(shares) > 1 else "",
        )
        return table

    def to(self, device) -> FeatureTable:
        return FeatureTable(self.feats.to(device), self.episode.to(device), self.label.to(device))

    def window(self, index: Tensor, length: int) -> tuple[Tensor, Tensor]:
        """The ``length`` frames ending at each ``index`` (B,): features (B, T, D) and which of them the LSTM may
        see (B, T): same episode, present, and not across the end of an earlier intervention segment."""
        n = self.episode.shape[0]
        # (B, T)
        idx = index.long().view(-1, 1) + torch.arange(1 - length, 1, device=index.device).view(1, -1)
        inb = (idx >= 0) & (idx < n)
        idc = idx.clamp(0, n - 1)
        not_pad = inb & (self.episode[idc] == self.episode[idc[:, -1:]])
        return self.feats[idc], window_valid_mask(not_pad, self.label[idc])


def build_feature_table(
    encode: Callable[[dict], Tensor], config, dataset_meta=None, dataset=None, batches=None
) -> FeatureTable:
    """The named step that makes stage 2's table: ``encode`` (the frozen extractor, batch -> (B, D)) over
    ``batches`` (single-frame batches with ``index``, ``episode_index``, the labels and ``config.image_keys``),
    else over the frames of ``dataset``, else of the training dataset that ``dataset_meta`` describes (opened here,
    without image transforms).

    Under data-parallel training each process encodes its share of a dataset's frames and they swap rows (a
    collective: every process builds its table at the same point); ``batches`` given by the caller are encoded in
    full by each."""
    if batches is None and dataset is None and dataset_meta is None:
        raise ValueError(
            "LHI policy: build_feature_cache needs batches, a dataset, or the policy's dataset_meta"
        )
    shared = batches is None and world()[1] > 1
    if batches is None:
        dataset = dataset if dataset is not None else open_dataset(dataset_meta, config.cache_video_backend)
        batches = frame_batches(
            dataset,
            config.image_keys,
            INTERVENTION,
            config.cache_batch_size,
            shard=world() if shared else (0, 1),
        )
    # a video dataset's frames come through a DataLoader, which draws a seed from the global generator: the
    # table leaves the training run's random stream as it found it
    with torch.random.fork_rng(devices=[]):
        return FeatureTable.build(encode, batches, INTERVENTION, gather=shared)


def check_table(live: Tensor, table_feats: Tensor) -> None:
    """The table must describe the very dataset being trained on: its rows of the first batch against the live
    extractor's features of that batch's images."""
    if not torch.allclose(live, table_feats, atol=1e-4, rtol=1e-3):
        raise RuntimeError(
            "LHI feature cache does not match the batch images (different dataset, "
            "or image transforms on?): set --policy.stage2_feature_cache=false"
        )


def image_window_mask(batch: dict, camera: str, label_key: str, b: int, t: int) -> Tensor:
    """Which frames of a batch's T-frame image windows (B, T) the LSTM may see (the table's rule, from the
    dataset's padding and intervention labels)."""
    pad = batch.get(camera + "_is_pad")
    not_pad = (
        ~pad.bool() if pad is not None else torch.ones(b, t, dtype=torch.bool, device=batch[camera].device)
    )
    lab = batch[label_key]
    return window_valid_mask(
        not_pad, lab.reshape(b, t, -1)[..., 0] if lab.ndim >= 2 and lab.shape[1] == t else None
    )
