"""The two reading patches. They change LeRobot for every dataset of a process, so they are opt-in: the plugin's
import (``lerobot_policy_lhi``, which every ``lerobot-*`` command runs) installs them only where the environment says
``LEROBOT_LHI_READING_PATCHES=1`` (:data:`READING_PATCHES_ENV`; ``lerobot-lhi reproduce`` sets it for its own commands,
so that LeRobot's peers read our image datasets as fast as our policy does). Elsewhere importing the plugin leaves
LeRobot's functions untouched.

=========================  =======================================================  ===============================
patch                      touches                                                  why
=========================  =======================================================  ===============================
``column_delta_queries``   ``DatasetReader._query_hf_dataset``                      speed: a sample's action chunk /
                                                                                    frame history decodes only its
                                                                                    own column (ACT's 10-step chunk,
                                                                                    4 cameras at 128 px: 93 -> ~11
                                                                                    ms/sample)
``unread_training_images`` ``lerobot.datasets.factory.make_train_eval_datasets``    speed: stage 2 (features from its
                           (and lerobot_train's binding of it)                      table) gets batches without the
                                                                                    cameras: data time 0.14 -> 0.02 s
                                                                                    per step of 32, same checkpoints
=========================  =======================================================  ===============================

The first returns exactly what LeRobot returns; the second acts only for a policy config that names cameras its
training does not read (``unread_training_cameras``; LeRobot's own have none).
"""

from __future__ import annotations

import os

from lerobot_lhi.lerobot_compat import require


def _column_view(reader, key: str):
    """``reader.hf_dataset`` narrowed to the column ``key`` (same transform), built once per loaded table: a
    ``select_columns`` costs ~6 ms, a row gather on the view ~0.4 ms."""
    views = reader.__dict__.setdefault("_lhi_column_views", {})
    source, view = views.get(key, (None, None))
    if source is not reader.hf_dataset:
        source, view = views[key] = reader.hf_dataset, reader.hf_dataset.select_columns([key])
    return view


def _query_by_column(self, query_indices: dict[str, list[int]]) -> dict:
    """LeRobot's ``DatasetReader._query_hf_dataset``, each key read from its own column view.

    LeRobot reads ``hf_dataset[key][rows]``; with the custom transform LeRobot sets (``hf_transform_to_torch``),
    ``datasets`` >= 4.4 turns that into a gather of whole rows, so every delta key of every sample decodes each image
    column of each row it touches (ACT's 10-step action chunk over 4 cameras: 40 PNG decodes thrown away). The
    transform works column by column, so the view gives the same tensors. Upstream's fix (huggingface/lerobot#4314)
    came after 0.6.1; this is its idea, not its code.
    """
    import torch

    to_rel = self._absolute_to_relative_idx
    return {
        key: torch.stack(_column_view(self, key)[q if to_rel is None else [to_rel[i] for i in q]][key])
        for key, q in query_indices.items()
        if key not in self._meta.video_keys
    }


LEROBOTS_QUERY = {}  # LeRobot's own _query_hf_dataset, once replaced (the tests compare against it)


# Retired by: huggingface/lerobot#4314 (each delta key read from its own column), in a release. Still needed while
# tests/test_compat_upstream.py::test_column_delta_queries_is_still_needed passes.
def column_delta_queries() -> None:
    """Make every LeRobotDataset of this process answer its delta-timestamp queries with :func:`_query_by_column`
    (idempotent; installed by the plugin's import)."""
    from lerobot.datasets.dataset_reader import DatasetReader

    if DatasetReader._query_hf_dataset is _query_by_column:
        return
    LEROBOTS_QUERY["fn"] = require(
        "column_delta_queries", DatasetReader, "_query_hf_dataset", ("query_indices",)
    )
    DatasetReader._query_hf_dataset = _query_by_column


def _drop_image_columns(dataset, keys: tuple[str, ...]) -> list[str]:
    """Remove the PNG-stored cameras ``keys`` from the rows ``dataset`` (a LeRobotDataset) reads, keeping LeRobot's
    transform; the cameras it dropped. A video camera is decoded by timestamp, not from the table: it stays."""
    reader, feats = getattr(dataset, "reader", None), dataset.meta.features
    drop = [k for k in keys if k in feats and feats[k]["dtype"] == "image"]
    if reader is None or getattr(reader, "hf_dataset", None) is None or not drop:
        return []
    from lerobot.datasets.io_utils import hf_transform_to_torch

    table = reader.hf_dataset.remove_columns(drop)
    table.set_transform(hf_transform_to_torch)  # what LeRobot's reader sets on the table it loads
    reader.hf_dataset = table
    return drop


def _train_eval_datasets(cfg):
    """LeRobot's ``make_train_eval_datasets``, then the cameras the policy's training never reads
    (``cfg.policy.unread_training_cameras``: our stage 2, which reads features from its table) dropped from both
    datasets' rows. Kept when image transforms are on, so that the policy can still refuse them."""
    import logging

    made = LEROBOTS_TRAIN_EVAL["fn"](cfg)
    keys = tuple(getattr(cfg.policy, "unread_training_cameras", ()) or ())
    if keys and not cfg.dataset.image_transforms.enable:
        for ds in (d for d in made if d is not None):
            if dropped := _drop_image_columns(ds, keys):
                logging.info(
                    "lerobot_compat.unread_training_images: %s not decoded (the policy's training does "
                    "not read them)",
                    ", ".join(dropped),
                )
    return made


LEROBOTS_TRAIN_EVAL = {}  # LeRobot's own make_train_eval_datasets, once replaced


# Retired by: `make_dataset` reads only the columns the policy needs: a policy-config property naming the features its
# training reads (or leaves out), passed on as the dataset's columns. Still needed while
# tests/test_compat_upstream.py::test_unread_training_images_is_still_needed passes.
def unread_training_images() -> None:
    """Make lerobot-train build its datasets with :func:`_train_eval_datasets` (idempotent; installed by the
    plugin's import, which lerobot-train runs after importing its modules: a process that has not loaded LeRobot's
    dataset factory trains nothing, and is left as it is)."""
    import sys

    factory = sys.modules.get("lerobot.datasets.factory")
    if factory is None or factory.make_train_eval_datasets is _train_eval_datasets:
        return
    LEROBOTS_TRAIN_EVAL["fn"] = own = require(
        "unread_training_images", factory, "make_train_eval_datasets", ("cfg",)
    )
    factory.make_train_eval_datasets = _train_eval_datasets
    for name in ("lerobot.scripts.lerobot_train", "__main__"):  # lerobot_train binds the name at its import
        script = sys.modules.get(name)
        if getattr(script, "make_train_eval_datasets", None) is own:
            script.make_train_eval_datasets = _train_eval_datasets


READING_PATCHES_ENV = (
    "LEROBOT_LHI_READING_PATCHES"  # "1": the plugin's import installs the two reading patches
)


def reading_patches_requested(environ=None) -> bool:
    """Whether ``environ`` (default ``os.environ``) opts this process in to the reading patches."""
    return (os.environ if environ is None else environ).get(READING_PATCHES_ENV, "") == "1"


def install_reading_patches() -> None:
    """:func:`column_delta_queries` and :func:`unread_training_images` (idempotent)."""
    column_delta_queries()
    unread_training_images()
