"""Every place this package reaches into LeRobot's internals, in one module (checked on lerobot ``CHECKED_ON``).

Each patch says what it fixes and what it touches; before touching anything it checks that LeRobot still has it in
the shape the patch was written for, and raises :class:`LeRobotChanged` naming the patch otherwise (a newer LeRobot
must fail loudly here, never record a subtly broken dataset). tests/test_lerobot_compat.py shows each patch's effect.

=========================  =======================================================  ===============================
patch                      touches                                                  why
=========================  =======================================================  ===============================
``batched_embed_images``   ``lerobot.datasets.dataset_writer.embed_images``         speed: measured 1.4 ms (video) /
                                                                                    1.6-2.1 ms (image) CPU per frame
                                                                                    with 4 cameras at 128 px
``fast_image_stats``       ``lerobot.datasets.compute_stats.                        speed, opt-in: 5.1 -> 3.1 ms CPU
                           auto_downsample_height_width``                           per frame, 2 cameras at 128 px
``close_files_as_written`` ``DatasetWriter._save_episode_data``,                    crash safety: no footer-less
                           ``LeRobotDatasetMetadata._save_episode_metadata`` /      parquet after a kill -9
                           ``._close_writer``
``atomic_metadata``        ``write_info`` / ``write_stats`` as                      crash safety: info.json is never
                           ``dataset_metadata`` and ``dataset_writer`` bind them,   seen empty or half written, and
                           and their ``pq`` (``ParquetWriter``)                     counts an episode only once its
                                                                                    stats are on disk; LeRobot's
                                                                                    reader sees the episode's rows
                                                                                    only then
``fast_png``               ``DatasetWriter._save_image``                            speed: image storage writes PNG
                                                                                    at zlib level 1 (LeRobot's own
                                                                                    level for video frames) instead
                                                                                    of 6: 9 -> ~2 ms CPU per 128 px
                                                                                    image; lossless, same pixels
``set_episode_column``     ``DatasetWriter.episode_buffer``                         Algorithm 2's labels, known only
                                                                                    at the episode's end
``column_delta_queries``   ``DatasetReader._query_hf_dataset``                      speed, reading (opt-in): a
                                                                                    sample's action chunk / frame
                                                                                    history decodes only its own
                                                                                    column (ACT's 10-step chunk, 4
                                                                                    cameras at 128 px: 93 -> ~11
                                                                                    ms/sample)
``unread_training_images`` ``lerobot.datasets.factory.make_train_eval_datasets``    speed, reading (opt-in): stage 2
                           (and lerobot_train's binding of it)                      (features from its table) gets
                                                                                    batches without the cameras:
                                                                                    data time 0.14 -> 0.02 s per
                                                                                    step of 32, same checkpoints
=========================  =======================================================  ===============================

The recorder applies the writing patches to its own dataset only. The two reading patches change LeRobot for every
dataset of a process, so they are opt-in: the plugin's import (``lerobot_policy_lhi``, which every ``lerobot-*``
command runs) installs them only where the environment says ``LEROBOT_LHI_READING_PATCHES=1``
(:data:`READING_PATCHES_ENV`; ``lerobot-lhi reproduce`` sets it for its own commands, so that LeRobot's peers read
our image datasets as fast as our policy does). Elsewhere importing the plugin leaves LeRobot's functions untouched.
The first returns exactly what LeRobot returns; the second acts only for a policy config that names cameras its
training does not read (``unread_training_cameras``; LeRobot's own have none).

Besides the patches, the private names of LeRobot and torch that the policy needs are reached here only:
:class:`SavesSettings` and :class:`ChecksSafetensors` (hooks LeRobot's saving and loading call without a public
way in), :func:`fast_cpu_bf16`, and the readers of LeRobot's state that change nothing: :func:`encoder_os_error` and
:func:`encoder_failure` (a streaming encoder's disk error), :func:`config_being_loaded` (which checkpoint's
config.json is being parsed) and :func:`lerobot_record_config` / :func:`lerobot_record_loop` (``lerobot-record``'s
rate and episodes, for the sim robot; the one write: its ``exit_early`` event, as the right-arrow key sets it). docs/DESIGN.md lists, for each, the upstream change that would retire it.
"""

from __future__ import annotations

import contextlib
import copy
import inspect
import os
import re
from importlib.metadata import version

import numpy as np

CHECKED_ON = ("0.6.1",)


class LeRobotChanged(RuntimeError):
    """LeRobot no longer has what a patch of this module relies on."""


def _require(patch: str, owner, attr: str, params: tuple[str, ...]):
    """``owner.attr`` as the patch expects it: present, callable, with exactly these parameter names."""
    fn = getattr(owner, attr, None)
    where = f"{getattr(owner, '__name__', type(owner).__name__)}.{attr}"
    if not callable(fn):
        found = "is missing"
    else:
        names = tuple(p for p in inspect.signature(fn).parameters if p != "self")
        if names == params:
            return fn
        found = f"now takes ({', '.join(names)}), the patch was written for ({', '.join(params)})"
    raise LeRobotChanged(
        f"lerobot_compat.{patch}: {where} {found} in lerobot {version('lerobot')} (checked on {', '.join(CHECKED_ON)}). "
        "Re-check the patch against this LeRobot (see lerobot_lhi/lerobot_compat.py) or pin lerobot."
    )


# ---------------------------------------------------------------------------------------------------- speed
def _embed_batched(dataset):
    """Same table as ``lerobot.datasets.io_utils.embed_images``, in one batched call instead of a per-row ``map``.

    LeRobot embeds the PNG bytes row by row (``map(embed_table_storage, batched=False)``), even for video datasets,
    which have no image column at all; ``embed_table_storage`` works on any Arrow table, so one call over the
    episode is equivalent, and video datasets skip it.
    """
    import datasets
    from datasets.table import embed_table_storage

    if not any(isinstance(ft, datasets.Image) for ft in dataset.features.values()):
        return dataset
    fmt = dataset.format
    dataset = dataset.with_format("arrow").map(embed_table_storage, batched=True, batch_size=None)
    return dataset.with_format(**fmt)


@contextlib.contextmanager
def batched_embed_images():
    """While inside, LeRobot's episode writer embeds images with :func:`_embed_batched`."""
    from lerobot.datasets import dataset_writer

    orig = _require("batched_embed_images", dataset_writer, "embed_images", ("dataset",))
    dataset_writer.embed_images = _embed_batched
    try:
        yield
    finally:
        dataset_writer.embed_images = orig


_STATS = {"depth": 0, "orig": None}


def _downsample_for_stats(img, target_size: int = 150, max_size_threshold: int = 300):
    """LeRobot's ``auto_downsample_height_width`` (CHW), plus: frames of 96-299 px are 2x-subsampled.

    It only feeds the per-episode image statistics: LeRobot's streaming encoder puts every full frame through a
    per-channel quantile histogram, as costly as the AV1 encoding itself at 128 px. On a 2x-subsampled frame mean
    and std agree to ~0.01 but tail quantiles (q01/q99) can move by up to ~0.1, since the thin wire is partly
    skipped; hence opt-in (``--dataset.fast_image_stats=true``). Frames below 96 px are untouched.
    """
    _, h, w = img.shape
    if max(h, w) >= max_size_threshold:
        return _STATS["orig"](img, target_size, max_size_threshold)
    return img[:, ::2, ::2] if max(h, w) >= 96 else img


@contextlib.contextmanager
def fast_image_stats():
    """While inside (re-entrant), LeRobot's image statistics read :func:`_downsample_for_stats`'s frames."""
    from lerobot.datasets import compute_stats

    if _STATS["depth"] == 0:
        _STATS["orig"] = _require(
            "fast_image_stats",
            compute_stats,
            "auto_downsample_height_width",
            ("img", "target_size", "max_size_threshold"),
        )
        compute_stats.auto_downsample_height_width = _downsample_for_stats
    _STATS["depth"] += 1
    try:
        yield
    finally:
        _STATS["depth"] -= 1
        if _STATS["depth"] == 0:
            compute_stats.auto_downsample_height_width = _STATS["orig"]


def fast_png(ds) -> None:
    """Make ``ds`` (a LeRobotDataset in write mode) write its PNG frames at zlib level 1.

    LeRobot's ``add_frame`` picks level 6 for image features (level 1 for the temporary frames of video ones); at
    128 px the level-6 encode is ~80 % of a recorded frame's CPU time with four cameras. PNG is lossless at every
    level: the stored pixels are the same, the files ~20 % larger.
    """
    writer = ds.writer
    save_image = _require("fast_png", writer, "_save_image", ("image", "fpath", "compress_level"))

    def save_image_fast(image, fpath, compress_level=1):
        return save_image(image, fpath, min(compress_level, 1))

    writer._save_image = save_image_fast


# ---------------------------------------------------------------------------------------------------- reading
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


def column_delta_queries() -> None:
    """Make every LeRobotDataset of this process answer its delta-timestamp queries with :func:`_query_by_column`
    (idempotent; installed by the plugin's import)."""
    from lerobot.datasets.dataset_reader import DatasetReader

    if DatasetReader._query_hf_dataset is _query_by_column:
        return
    LEROBOTS_QUERY["fn"] = _require(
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


def unread_training_images() -> None:
    """Make lerobot-train build its datasets with :func:`_train_eval_datasets` (idempotent; installed by the
    plugin's import, which lerobot-train runs after importing its modules: a process that has not loaded LeRobot's
    dataset factory trains nothing, and is left as it is)."""
    import sys

    factory = sys.modules.get("lerobot.datasets.factory")
    if factory is None or factory.make_train_eval_datasets is _train_eval_datasets:
        return
    LEROBOTS_TRAIN_EVAL["fn"] = own = _require(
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


# ---------------------------------------------------------------------------------------------------- crash safety
def close_files_as_written(ds) -> None:
    """Close each parquet file of ``ds`` (a LeRobotDataset in write mode) the moment LeRobot has written an
    episode into it.

    LeRobot keeps its data and episode-metadata parquet writers open across episodes (footers are written only by
    ``finalize()``), and its ``save_episode`` writes the data parquet, then waits for the video encoders (the
    longest part), then the episode-metadata parquet, then ``info.json``. Closing each parquet right after its
    write means that at every instant of a save the files on disk are complete: a kill -9 leaves at worst complete
    files of an episode that ``info.json`` does not count yet, never a footer-less parquet that breaks
    ``LeRobotDataset(root)``. The next write opens a new file, as the recorder caps files at one episode each.
    """
    writer, meta = ds.writer, ds.meta
    save_data = _require("close_files_as_written", writer, "_save_episode_data", ("episode_buffer",))
    save_meta = _require("close_files_as_written", meta, "_save_episode_metadata", ("episode_dict",))
    _require("close_files_as_written", writer, "close_writer", ())
    _require("close_files_as_written", meta, "_close_writer", ())

    def save_data_closed(episode_buffer):
        out = save_data(episode_buffer)
        writer.close_writer()
        return out

    def save_meta_closed(episode_dict):
        save_meta(episode_dict)
        meta._close_writer()  # flushes LeRobot's metadata buffer, then writes the footer

    writer._save_episode_data = save_data_closed
    meta._save_episode_metadata = save_meta_closed


def _fsync(path) -> None:
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def _replace_with(write, obj, root, name: str, just_before=None) -> None:
    """LeRobot's own ``write(obj, tmp)`` (same bytes), then ``fsync`` and an atomic rename onto ``root/meta/name``;
    ``just_before()`` runs between the two (so that what it does and the rename are microseconds apart)."""
    import shutil
    from pathlib import Path

    tmp = Path(root) / "tmp_lhi_meta"  # repair() and finalize() remove tmp* folders a kill leaves
    with os_error_naming(tmp / "meta" / name):
        write(obj, tmp)
        _fsync(tmp / "meta" / name)
    if just_before is not None:
        just_before()
    os.replace(tmp / "meta" / name, Path(root) / "meta" / name)
    shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def os_error_naming(path):
    """An ``OSError`` of the block that names no file names ``path``: a failed write (a full disk) is reported by
    Python's and pyarrow's writers without the file it was writing."""
    try:
        yield
    except OSError as e:
        if e.filename is None and e.errno:
            raise OSError(e.errno, e.strerror or os.strerror(e.errno), os.fspath(path)) from e
        raise


class _NamedParquetWriter:
    """A ``ParquetWriter`` whose failed writes name its file (pyarrow's ``OSError`` does not)."""

    def __init__(self, writer, path: str):
        self._writer, self._path = writer, path

    def __getattr__(self, name):
        attr = getattr(self._writer, name)
        if not callable(attr):
            return attr

        def call(*args, **kwargs):
            with os_error_naming(self._path):
                return attr(*args, **kwargs)

        return call


class _StagedParquet:
    """``pyarrow.parquet`` whose ``ParquetWriter`` writes ``<path>.tmp`` instead of ``path``: LeRobot's reader
    (``*/*.parquet``) does not see the file until :meth:`publish` renames it into place."""

    def __init__(self, pq):
        self._pq, self.staged = pq, []

    def __getattr__(self, name):
        return getattr(self._pq, name)

    def ParquetWriter(self, where, *args, **kwargs):  # noqa: N802  (pyarrow's name)
        final = os.fspath(where)
        self.staged.append(final)
        with os_error_naming(final + ".tmp"):
            return _NamedParquetWriter(
                self._pq.ParquetWriter(final + ".tmp", *args, **kwargs), final + ".tmp"
            )

    def publish(self) -> None:
        for final in self.staged:
            with os_error_naming(final + ".tmp"):
                _fsync(final + ".tmp")
        for final in self.staged:
            os.replace(final + ".tmp", final)
        self.staged.clear()


@contextlib.contextmanager
def atomic_metadata(committed_episodes: int):
    """While saving one episode: LeRobot's ``meta/info.json`` and ``meta/stats.json`` writes become atomic
    renames, the ``info.json`` that counts the new episode (more than ``committed_episodes``) is written only
    after ``stats.json``, and the episode's data and episode-metadata parquet files are written under a ``.tmp``
    name and renamed into place just before that ``info.json``.

    LeRobot rewrites both json files in place (``open(path, "w")``: a kill inside leaves them empty or cut short),
    writes ``info.json`` before ``stats.json``, and writes the episode's parquet files where its reader loads every
    ``data/*/*.parquet`` (a kill before ``info.json`` counts the episode would leave its rows visible, uncounted).
    Here the rename of the counting ``info.json`` is the episode's commit point: before it the dataset is the
    previous one (the recorder's journal rolls the rest back), after it every file of the episode is complete; the
    only moment a plain reader sees rows ``info.json`` does not count is between the parquet renames and that one.
    The parquet files must be closed by then (:func:`close_files_as_written`). Patches the modules' bindings for
    the block only.
    """
    import pyarrow.parquet as pq
    from lerobot.datasets import dataset_metadata, dataset_writer

    info_fn = _require("atomic_metadata", dataset_metadata, "write_info", ("info", "local_dir"))
    stats_fn = _require("atomic_metadata", dataset_metadata, "write_stats", ("stats", "local_dir"))
    for module, name, value in (
        (dataset_writer, "write_info", info_fn),
        (dataset_writer, "pq", pq),
        (dataset_metadata, "pq", pq),
    ):
        if getattr(module, name, None) is not value:
            raise LeRobotChanged(
                f"lerobot_compat.atomic_metadata: {module.__name__} no longer binds {name} as the patch expects "
                f"in lerobot {version('lerobot')} (checked on {', '.join(CHECKED_ON)})."
            )
    held: list = []  # the counting info, until stats.json is written
    staged = _StagedParquet(pq)

    def write_info(info, local_dir):
        if info.total_episodes > committed_episodes:
            held[:] = [(copy.deepcopy(info), local_dir)]
        else:
            _replace_with(info_fn, info, local_dir, "info.json")

    def write_stats(stats, local_dir):
        _replace_with(stats_fn, stats, local_dir, "stats.json")
        commit()

    def commit():
        if held:
            (info, local_dir), held[:] = held[0], []
            _replace_with(info_fn, info, local_dir, "info.json", just_before=staged.publish)

    dataset_metadata.write_info = dataset_writer.write_info = write_info
    dataset_metadata.write_stats = write_stats
    dataset_metadata.pq = dataset_writer.pq = staged
    try:
        yield
        commit()  # a LeRobot that wrote no stats after counting the episode
    finally:
        dataset_metadata.write_info = dataset_writer.write_info = info_fn
        dataset_metadata.write_stats = stats_fn
        dataset_metadata.pq = dataset_writer.pq = pq


# LeRobot's StreamingVideoEncoder passes an encoder thread's exception on as text only:
# "Encoder thread for <key> failed: <str(exc)>" (finish_episode) or "... crashed: ..." (add_frame)
_ENCODER_FAILED = re.compile(
    r"Encoder thread for (?P<key>\S+) (?:failed|crashed): \[Errno (?P<errno>\d+)\] (?P<text>.*)"
)


def encoder_os_error(exc: BaseException, ds) -> OSError | None:
    """The ``OSError`` behind a failure of ``ds``'s streaming video encoder (a full disk: ``RuntimeError: Encoder
    thread for observation.images.left failed: [Errno 28] No space left on device``), else None.

    The encoder thread hands only ``str(exc)`` to the recording thread, so the errno is read back from that text;
    the file is the one the thread was writing (the encoder's temporary video of that camera), as LeRobot keeps
    it, else the path the text names."""
    m = _ENCODER_FAILED.match(str(exc)) if isinstance(exc, RuntimeError) else None
    if m is None:
        return None
    text, named = m["text"], None
    if (q := re.match(r"(?P<text>.*?): '(?P<file>[^']+)'$", text)) is not None:
        text, named = q["text"], q["file"]
    encoder = getattr(getattr(ds, "writer", None), "_streaming_encoder", None)
    path = getattr(encoder, "_video_paths", {}).get(m["key"]) or named
    return OSError(int(m["errno"]), text or os.strerror(int(m["errno"])), None if path is None else str(path))


def encoder_failure(ds) -> RuntimeError | None:
    """The error of a streaming encoder thread of ``ds`` that has died (a full disk under its video file), as
    LeRobot's ``add_frame`` reports it (``Encoder thread for <key> crashed: ...``), else None.

    LeRobot notices a dead encoder only at the next ``add_frame`` or in ``finish_episode``, late in
    ``save_episode``; the recorder asks before its own first write of the save, so that the write that failed first
    (the video's) is the one named. The error stays in the thread's result queue for LeRobot."""
    import queue

    encoder = getattr(getattr(ds, "writer", None), "_streaming_encoder", None)
    for key, thread in getattr(encoder, "_threads", {}).items():
        if thread.is_alive():
            continue
        results = encoder._result_queues[key]
        try:
            status, msg = results.get_nowait()
        except queue.Empty:
            continue
        results.put((status, msg))
        if status == "error":
            return RuntimeError(f"Encoder thread for {key} crashed: {msg}")
    return None


def abandon_writer(ds) -> None:
    """Release ``ds``'s writer (image-writer threads, streaming encoders, open parquet files) without flushing
    anything: after a failed write its episode buffer is half consumed and its metadata buffer may hold an episode
    that ``info.json`` never counted, which ``finalize()`` (or LeRobot's ``__del__`` safety net) would write."""
    writer, meta = ds.writer, ds.meta
    if writer is None:
        return
    writer.episode_buffer = None
    with contextlib.suppress(Exception):
        if writer.image_writer is not None:
            writer.image_writer.stop()
    with contextlib.suppress(Exception):
        writer.cancel_pending_videos()
    if getattr(meta, "_metadata_buffer", None):
        meta._metadata_buffer.clear()
    for owner in (writer, meta):
        pq = getattr(owner, "_pq_writer", None)
        with contextlib.suppress(Exception):
            if pq is not None:
                pq.close()
        owner._pq_writer = None
        owner._finalized = True
    ds._is_finalized = True


# ---------------------------------------------------------------------------------------------------- labels
def set_episode_column(ds, key: str, values) -> None:
    """Overwrite the per-frame column ``key`` of the episode in progress in ``ds`` (labels known only at its end:
    Algorithm 2's recovery steps). LeRobot has no API for this; its writer keeps the episode as
    ``episode_buffer = {"size": n, key: [one value per frame], ...}`` until ``save_episode``."""
    buf = getattr(ds.writer, "episode_buffer", None)
    if (
        not isinstance(buf, dict)
        or not isinstance(buf.get("size"), int)
        or not isinstance(buf.get(key), list)
    ):
        raise LeRobotChanged(
            f"lerobot_compat.set_episode_column: DatasetWriter.episode_buffer is no longer a dict with 'size' and a "
            f"list per feature ({key!r}) in lerobot {version('lerobot')} (checked on {', '.join(CHECKED_ON)})."
        )
    values = np.asarray(values)
    if len(values) != buf["size"]:
        raise ValueError(f"{key}: {len(values)} values for an episode of {buf['size']} frames")
    ft = ds.meta.features[key]
    buf[key] = [np.asarray(v, dtype=np.dtype(ft["dtype"])).reshape(tuple(ft["shape"])) for v in values]


# ---------------------------------------------------------------------------------------------------- hooks
class SavesSettings:
    """Mixin for a ``PreTrainedConfig`` whose ``__post_init__`` resolves settings for the machine it runs on
    (``LHIConfig.use_amp="auto"``): config.json gets each setting as it was given (``self._settings``: field ->
    value), so a checkpoint does not carry one machine's answer to another.

    LeRobot writes config.json in ``PreTrainedConfig._save_pretrained(save_directory)``, which
    ``PreTrainedPolicy`` calls directly: the one place to do it."""

    _settings: dict

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        from lerobot.configs.policies import PreTrainedConfig

        # checked when the subclass is defined: an override of a renamed hook would never run, silently
        _require("SavesSettings", PreTrainedConfig, "_save_pretrained", ("save_directory",))

    def _save_pretrained(self, save_directory) -> None:
        resolved = {name: getattr(self, name) for name in self._settings}
        for name, value in self._settings.items():
            setattr(self, name, value)
        try:
            super()._save_pretrained(save_directory)
        finally:
            for name, value in resolved.items():
                setattr(self, name, value)


def config_being_loaded() -> tuple[str, tuple[str, ...]] | None:
    """The checkpoint whose ``config.json`` LeRobot's ``PreTrainedConfig.from_pretrained`` is parsing on this
    thread's stack, as ``(its folder or hub id, the fields its CLI overrides set)``; None for a config built from
    flags alone (``--policy.type=lhi``).

    LeRobot parses a temporary copy of the file with draccus, so a config's ``__post_init__`` cannot tell a value
    of the checkpoint's from one of a flag's; the loader's own frame holds both (``model_id``, ``cli_overrides``).
    Only read (on an error path, to name the file), never changed."""
    import sys

    from lerobot.configs.policies import PreTrainedConfig

    code = PreTrainedConfig.from_pretrained.__func__.__code__
    if not {"model_id", "cli_overrides"} <= set(code.co_varnames):
        raise LeRobotChanged(
            f"lerobot_compat.config_being_loaded: PreTrainedConfig.from_pretrained has no model_id / cli_overrides "
            f"in lerobot {version('lerobot')} (checked on {', '.join(CHECKED_ON)})"
        )
    frame = sys._getframe(1)
    while frame is not None and frame.f_code is not code:
        frame = frame.f_back
    if frame is None:
        return None
    local = frame.f_locals
    overrides = tuple(
        a.split("=", 1)[0].removeprefix("--") for a in local.get("cli_overrides") or () if isinstance(a, str)
    )
    return str(local["model_id"]), overrides


def _lerobot_record_frame(name: str, names: tuple[str, ...]):
    """The innermost frame of ``lerobot.scripts.lerobot_record.<name>`` on this thread's stack (None where the
    process is not inside LeRobot's ``lerobot-record``), checked to hold the local ``names``."""
    import sys

    module = sys.modules.get("lerobot.scripts.lerobot_record")
    fn = getattr(module, name, None)
    if fn is None:
        return None
    fn = inspect.unwrap(fn)  # record is wrapped by LeRobot's parser (functools.wraps)
    # record_loop by safe_stop_image_writer, which keeps it in its closure only
    inner = [
        c.cell_contents for c in fn.__closure__ or () if getattr(c.cell_contents, "__name__", "") == name
    ]
    code = (inner[0] if inner else fn).__code__
    if not set(names) <= set(code.co_varnames):
        raise LeRobotChanged(
            f"lerobot_compat: lerobot_record.{name} has no {' / '.join(names)} in lerobot {version('lerobot')} "
            f"(checked on {', '.join(CHECKED_ON)})"
        )
    frame = sys._getframe(2)
    while frame is not None and frame.f_code is not code:
        frame = frame.f_back
    return frame


def lerobot_record_config():
    """``lerobot-record``'s ``RecordConfig`` while its ``record(cfg)`` runs on this thread's stack (a robot made
    there, before the dataset is created, can refuse a ``--dataset.*`` it cannot honour), else None. LeRobot hands a
    robot nothing of the recording: this reads the caller's frame, never changes it."""
    frame = _lerobot_record_frame("record", ("cfg",))
    return None if frame is None else frame.f_locals["cfg"]


def lerobot_record_loop() -> tuple[dict, bool, float] | None:
    """Inside ``lerobot-record``'s ``record_loop`` (it calls the robot's ``get_observation`` / ``send_action``):
    ``(events, recording, episode)``, else None. ``events`` is its keyboard-events dict, the loop's one way to end an
    episode early (``events["exit_early"] = True``, what the right-arrow key does); ``recording``: the loop writes a
    dataset episode (False: the reset period between two); ``episode``: the loop's start time, new for each
    ``record_loop`` call. A robot that knows where its episodes end (a simulation) uses them to make one of its
    episodes one dataset episode; LeRobot offers a robot no hook for it."""
    frame = _lerobot_record_frame("record_loop", ("events", "dataset", "start_episode_t"))
    if frame is None:
        return None
    local = frame.f_locals
    return local["events"], local["dataset"] is not None, local["start_episode_t"]


class ChecksSafetensors:
    """Mixin for a ``PreTrainedPolicy``: ``from_pretrained`` checks model.safetensors' header first, so a truncated or
    foreign file is a UserError naming it instead of an error inside safetensors.

    LeRobot reads the weights in the classmethod ``PreTrainedPolicy._load_as_safetensor(model, model_file,
    map_location, strict)``, after the config: the one place that sees the file."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        from lerobot.policies.pretrained import PreTrainedPolicy

        _require(
            "ChecksSafetensors",
            PreTrainedPolicy,
            "_load_as_safetensor",
            ("model", "model_file", "map_location", "strict"),
        )

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        from safetensors import SafetensorError, safe_open

        from lerobot_lhi.errors import UserError

        try:
            with safe_open(model_file, framework="pt") as f:
                f.keys()
        except (SafetensorError, OSError) as e:
            raise UserError(
                f"{cls.__name__}: {model_file} is unreadable ({e})",
                fix="the file is truncated or not a safetensors file: copy the checkpoint again",
            ) from None
        return super()._load_as_safetensor(model, model_file, map_location, strict)


def fast_cpu_bf16() -> bool:
    """True where the CPU has bf16 instructions (AVX512-BF16 or AMX). Elsewhere bf16 is emulated and slower than
    fp32: ~6x for a CNN² training step on an AVX2-only EPYC, 2.6x on an AVX-512 Xeon without AVX512-BF16 (128², one
    thread). torch says so only through private checks (``torch.cpu._is_avx512_bf16_supported``,
    ``_is_amx_tile_supported``); oneDNN's ``torch.ops.mkldnn._is_mkldnn_bf16_supported`` also says yes for plain
    AVX-512, so it cannot be the test. A torch without them: False, fp32 (the safe side)."""
    import torch

    checks = [
        getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    ]
    try:
        return any(bool(check()) for check in checks if callable(check))
    except Exception:  # noqa: BLE001  (a private check that changed its mind about its arguments: fp32)
        return False


def clear_action_queue(policy) -> None:
    """Empty a LeRobot chunking policy's queued actions (``policy._queues["action"]``: Diffusion keeps them there),
    so that the next ``select_action`` predicts a new chunk (the policy benchmark times that)."""
    queues = getattr(policy, "_queues", None)
    if not isinstance(queues, dict) or "action" not in queues:
        raise LeRobotChanged(
            f"lerobot_compat.clear_action_queue: {type(policy).__name__}._queues is no longer a dict "
            f"with an 'action' queue in lerobot {version('lerobot')} (checked on "
            f"{', '.join(CHECKED_ON)})."
        )
    queues["action"].clear()
