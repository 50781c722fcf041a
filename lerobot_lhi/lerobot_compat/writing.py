"""The recorder's patches of the LeRobotDataset it writes (applied to that dataset, or for a block only):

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
=========================  =======================================================  ===============================

Besides the patches, two helpers read a failed writer's private state: :func:`encoder_os_error` (the OSError
behind a streaming encoder's failure) and :func:`abandon_writer` (release a writer without flushing it).
"""

from __future__ import annotations

import contextlib
import copy
import os
import re
from importlib.metadata import version

import numpy as np

from lerobot_lhi.lerobot_compat import CHECKED_ON, LeRobotChanged, require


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


# Retired by: `embed_images` calls `embed_table_storage` once per episode (`batched=True, batch_size=None`) and
# returns a table without `Image` columns untouched. Still needed while
# tests/test_compat_upstream.py::test_batched_embed_images_is_still_needed passes.
@contextlib.contextmanager
def batched_embed_images():
    """While inside, LeRobot's episode writer embeds images with :func:`_embed_batched`."""
    from lerobot.datasets import dataset_writer

    orig = require("batched_embed_images", dataset_writer, "embed_images", ("dataset",))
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


# Retired by: the image-statistics subsampling made a parameter of the stats computation (a size threshold, or a
# stride). Still needed while tests/test_compat_upstream.py::test_fast_image_stats_is_still_needed passes.
@contextlib.contextmanager
def fast_image_stats():
    """While inside (re-entrant), LeRobot's image statistics read :func:`_downsample_for_stats`'s frames."""
    from lerobot.datasets import compute_stats

    if _STATS["depth"] == 0:
        _STATS["orig"] = require(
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


# Retired by: the PNG compress level of image storage as a `LeRobotDataset.create` argument. Still needed while
# tests/test_compat_upstream.py::test_fast_png_is_still_needed passes.
def fast_png(ds) -> None:
    """Make ``ds`` (a LeRobotDataset in write mode) write its PNG frames at zlib level 1.

    LeRobot's ``add_frame`` picks level 6 for image features (level 1 for the temporary frames of video ones); at
    128 px the level-6 encode is ~80 % of a recorded frame's CPU time with four cameras. PNG is lossless at every
    level: the stored pixels are the same, the files ~20 % larger.
    """
    writer = ds.writer
    save_image = require("fast_png", writer, "_save_image", ("image", "fpath", "compress_level"))

    def save_image_fast(image, fpath, compress_level=1):
        return save_image(image, fpath, min(compress_level, 1))

    writer._save_image = save_image_fast


# Retired by: a writer option that closes (footers) each parquet file when its episode is saved, before `info.json`
# counts the episode. Still needed while tests/test_compat_upstream.py::test_close_files_as_written_is_still_needed
# passes.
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
    save_data = require("close_files_as_written", writer, "_save_episode_data", ("episode_buffer",))
    save_meta = require("close_files_as_written", meta, "_save_episode_metadata", ("episode_dict",))
    require("close_files_as_written", writer, "close_writer", ())
    require("close_files_as_written", meta, "_close_writer", ())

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


# Retired by: a transactional `save_episode`: `info.json` / `stats.json` replaced by atomic renames, the episode's
# parquet files written under temporary names and renamed into place with the `info.json` that counts them. Still
# needed while tests/test_compat_upstream.py::test_atomic_metadata_is_still_needed passes.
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

    info_fn = require("atomic_metadata", dataset_metadata, "write_info", ("info", "local_dir"))
    stats_fn = require("atomic_metadata", dataset_metadata, "write_stats", ("stats", "local_dir"))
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


# Retired by: the streaming encoder re-raises its thread's exception (an `OSError` with its `filename`) from
# `add_frame` / `finish_episode`. Still needed while
# tests/test_compat_upstream.py::test_encoder_os_error_is_still_needed passes.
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


# Retired by: a public way to drop a failed writer (its threads, encoders and open parquet files) without flushing it.
# Still needed while tests/test_compat_upstream.py::test_abandon_writer_is_still_needed passes.
def encoder_failure(ds) -> RuntimeError | None:
    """The error of a streaming encoder thread of ``ds`` that has died (a full disk under its video file), as
    LeRobot's ``add_frame`` reports it (``Encoder thread for <key> crashed: ...``), else None.

    LeRobot notices a dead encoder only at the next ``add_frame`` or in ``finish_episode``, late in
    ``save_episode``; the recorder asks before its own first write of the save, so that the write that failed first
    (the video's) is the one named. The error stays in the thread's result queue for LeRobot.

    Retired by: LeRobot's save_episode checking its encoders before it writes anything."""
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
# Retired by: a public way to give per-frame values known only at the episode's end, e.g. `save_episode(columns={key:
# values})`. Still needed while tests/test_compat_upstream.py::test_set_episode_column_is_still_needed passes.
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
