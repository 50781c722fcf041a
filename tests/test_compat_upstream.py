"""What the installed LeRobot (and torch) still do that each patch or hook of ``lerobot_compat`` works around: one
test per patch, named after it. A failure here is news, not a bug: upstream changed the behaviour the patch exists
for, so check the patch's "Retired by" comment and drop it (with its test) if upstream now does the job."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch
from compat_fixtures import (
    add_episode,
    chunked,
    parquets,
    readable,
    two_camera_set,
    writable_dataset,
    zlib_level_bits,
)

ds = pytest.fixture(name="ds")(writable_dataset)


# ---------------------------------------------------------------------------------------------------- writing
def test_batched_embed_images_is_still_needed(tmp_path, monkeypatch):
    """LeRobot embeds image bytes one row at a time, and walks a table without any image column too."""
    import datasets
    from lerobot.datasets import io_utils
    from PIL import Image

    calls = [0]
    real = io_utils.embed_table_storage
    monkeypatch.setattr(
        io_utils,
        "embed_table_storage",
        lambda *a, **k: (calls.__setitem__(0, calls[0] + 1), real(*a, **k))[1],
    )
    paths = [str(tmp_path / f"{i}.png") for i in range(4)]
    for p in paths:
        Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(p)
    images = datasets.Dataset.from_dict({"img": paths}, features=datasets.Features({"img": datasets.Image()}))
    io_utils.embed_images(images)
    assert calls[0] == 4
    io_utils.embed_images(datasets.Dataset.from_dict({"x": [1, 2, 3]}))
    assert calls[0] == 4 + 3


def test_fast_image_stats_is_still_needed():
    """LeRobot's image statistics read every pixel of a frame below 150 px, with no parameter to subsample it."""
    from lerobot.datasets import compute_stats

    assert compute_stats.auto_downsample_height_width(np.zeros((3, 128, 128), np.uint8)).shape == (
        3,
        128,
        128,
    )
    assert list(inspect.signature(compute_stats.compute_episode_stats).parameters) == [
        "episode_data",
        "features",
        "quantile_list",
    ]


def test_close_files_as_written_is_still_needed(ds):
    """Right after LeRobot's save_episode the data parquet has no footer yet (a kill -9 would leave it unreadable)."""
    add_episode(ds)
    ds.save_episode()
    (data,) = parquets(ds.root)
    assert data.parent.parent.name == "data" and not readable(data)


def test_atomic_metadata_is_still_needed(ds, monkeypatch):
    """LeRobot writes the info.json that counts a new episode before its stats.json, each in place."""
    from lerobot.datasets import dataset_metadata, io_utils

    order = []
    for name in ("write_info", "write_stats"):
        real = getattr(dataset_metadata, name)
        monkeypatch.setattr(
            dataset_metadata,
            name,
            lambda obj, root, real=real, name=name: (order.append(name), real(obj, root))[1],
        )
    add_episode(ds)
    ds.save_episode()
    assert order[:2] == ["write_info", "write_stats"]
    # a plain json dump onto the file itself, no temporary file renamed into place
    source = inspect.getsource(io_utils.write_json)
    assert "open(" in source and "replace(" not in source and "rename(" not in source


def test_fast_png_is_still_needed(ds, tmp_path):
    """LeRobot writes image-storage frames as PNG at zlib level 6, and its dataset has no option for the level."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    add_episode(ds, n=1)
    png = sorted((tmp_path / "ds" / "images").rglob("*.png"))[0]
    assert zlib_level_bits(png.read_bytes()) == 2  # level 6 (the default)
    assert not [p for p in inspect.signature(LeRobotDataset.create).parameters if "compress" in p]


def test_set_episode_column_is_still_needed():
    """LeRobot has no way to hand save_episode per-frame values known only at the episode's end."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert list(inspect.signature(LeRobotDataset.save_episode).parameters) == [
        "self",
        "episode_data",
        "parallel_encoding",
    ]


def test_encoder_os_error_is_still_needed():
    """LeRobot's streaming encoder passes its thread's exception on as a RuntimeError's text, not as the OSError."""
    from lerobot.datasets import video_utils

    source = inspect.getsource(video_utils.StreamingVideoEncoder)
    assert 'raise RuntimeError(f"Encoder thread for {video_key} failed: {data}")' in source
    assert 'raise RuntimeError(f"Encoder thread for {video_key} crashed: {msg}")' in source


def test_encoder_failure_is_still_needed():
    """LeRobot's streaming encoder has no public way to ask whether a thread died: only its private thread and
    result-queue dicts tell."""
    from lerobot.datasets import video_utils

    public = [n for n in vars(video_utils.StreamingVideoEncoder) if not n.startswith("_")]
    assert not [n for n in public if "fail" in n or "alive" in n or "error" in n], public
    source = inspect.getsource(video_utils.StreamingVideoEncoder)
    assert "self._threads" in source and "self._result_queues" in source


def test_abandon_writer_is_still_needed():
    """LeRobot's writer has no public way to drop a failed episode's buffers and open files without flushing them:
    its public methods are still these (a new one may be that way)."""
    from lerobot.datasets.dataset_writer import DatasetWriter

    assert sorted(n for n in vars(DatasetWriter) if not n.startswith("_")) == [
        "add_frame",
        "cancel_pending_videos",
        "cleanup_interrupted_episode",
        "clear_episode_buffer",
        "close_writer",
        "finalize",
        "flush_pending_videos",
        "save_episode",
        "start_image_writer",
        "stop_image_writer",
    ]


# ---------------------------------------------------------------------------------------------------- reading
def test_column_delta_queries_is_still_needed(tmp_path, monkeypatch):
    """LeRobot's delta query decodes every image column of every row it gathers (here: an action chunk of 3)."""
    from lerobot.datasets.dataset_reader import DatasetReader

    from lerobot_lhi.lerobot_compat import reading

    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    lerobots = reading.LEROBOTS_QUERY.get("fn", DatasetReader._query_hf_dataset)
    assert lerobots is not reading._query_by_column
    _, decodes = chunked(two_camera_set(tmp_path), lerobots)
    assert decodes == 9 * 2 * (1 + 3)  # 9 frames x 2 cameras, for the frame and again for each chunk row


def test_unread_training_images_is_still_needed():
    """LeRobot's training datasets cannot leave columns out: neither the factory nor the dataset takes a choice of
    features."""
    from lerobot.datasets import factory
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert list(inspect.signature(factory.make_train_eval_datasets).parameters) == ["cfg"]
    params = inspect.signature(LeRobotDataset.__init__).parameters
    assert not [p for p in params if "column" in p or "feature" in p]


# ---------------------------------------------------------------------------------------------------- hooks
def test_saves_settings_is_still_needed():
    """LeRobot's policy configs take use_amp as a plain bool (no "auto" resolved at load), and config.json is
    written by the private _save_pretrained alone."""
    from lerobot.configs.policies import PreTrainedConfig

    assert PreTrainedConfig.__dataclass_fields__["use_amp"].type in (bool, "bool")
    assert "_save_pretrained" in vars(PreTrainedConfig)


def test_checks_safetensors_is_still_needed(tmp_path):
    """LeRobot loads an unreadable model.safetensors without saying which file it was."""
    from lerobot.policies.pretrained import PreTrainedPolicy

    bad = tmp_path / "model.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(Exception) as caught:  # noqa: PT011  (whatever safetensors raises)
        PreTrainedPolicy._load_as_safetensor.__func__(
            PreTrainedPolicy, torch.nn.Linear(1, 1), str(bad), "cpu", True
        )
    assert str(bad) not in str(caught.value)


def test_config_being_loaded_is_still_needed():
    """LeRobot parses a checkpoint's config.json from a temporary copy, so the config cannot name the file it came
    from; the loader's frame holds it (model_id, cli_overrides)."""
    from lerobot.configs.policies import PreTrainedConfig

    source = inspect.getsource(PreTrainedConfig.from_pretrained)
    assert "tempfile" in source or "NamedTemporaryFile" in source or "TemporaryDirectory" in source
    assert {"model_id", "cli_overrides"} <= set(
        PreTrainedConfig.from_pretrained.__func__.__code__.co_varnames
    )


def test_lerobot_record_readers_are_still_needed():
    """LeRobot's Robot has no hook for its rate or for ending an episode, so lhi_sim_wire reads lerobot-record's
    frames (record's cfg, record_loop's events)."""
    from lerobot.robots.robot import Robot

    assert not [n for n in ("fps", "episode_done", "reset") if n in vars(Robot)]


def test_fast_cpu_bf16_is_still_needed():
    """torch says whether the CPU runs bf16 natively only through private checks; its public query names the vector
    ISA alone."""
    assert not [n for n in dir(torch.cpu) if "bf16" in n.lower() and not n.startswith("_")]
    assert "bf16" not in torch.backends.cpu.get_cpu_capability().lower()


def test_clear_action_queue_is_still_needed():
    """LeRobot's Diffusion policy has no public way to drop its queued actions alone (``reset`` clears its
    observation history too)."""
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    assert not [n for n in dir(DiffusionPolicy) if "queue" in n.lower() and not n.startswith("_")]
    assert "_queues" in inspect.getsource(DiffusionPolicy.reset)
