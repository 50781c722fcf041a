"""lerobot_compat: each patch does what it is for, against the installed LeRobot, and fails loudly,
naming itself, when LeRobot changes underneath it."""

from __future__ import annotations

import os

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from compat_fixtures import (
    add_episode,
    chunked,
    counting_decodes,
    parquets,
    readable,
    two_camera_set,
    writable_dataset,
    zlib_level_bits,
)

from lerobot_lhi import lerobot_compat as C
from lerobot_lhi.lerobot_compat import hooks as H, reading as R, writing as W

ds = pytest.fixture(name="ds")(writable_dataset)


def test_batched_embed_is_one_call_with_lerobots_result(tmp_path, monkeypatch):
    import datasets
    import datasets.table
    from lerobot.datasets import dataset_writer, io_utils
    from PIL import Image

    paths = []
    for i in range(5):
        paths.append(str(tmp_path / f"{i}.png"))
        Image.fromarray(np.full((8, 8, 3), i * 40, np.uint8)).save(paths[-1])
    table = datasets.Dataset.from_dict(
        {"img": paths, "x": list(range(5))},
        features=datasets.Features({"img": datasets.Image(), "x": datasets.Value("int64")}),
    )
    calls = {"lerobot": 0, "ours": 0}
    real = datasets.table.embed_table_storage

    def counting(who):
        def f(*a, **k):
            calls[who] += 1
            return real(*a, **k)

        return f

    monkeypatch.setattr(io_utils, "embed_table_storage", counting("lerobot"))
    monkeypatch.setattr(datasets.table, "embed_table_storage", counting("ours"))
    theirs = io_utils.embed_images(table)
    with W.batched_embed_images():
        assert dataset_writer.embed_images is W._embed_batched
        ours = dataset_writer.embed_images(table)
    assert dataset_writer.embed_images is io_utils.embed_images
    assert calls == {"lerobot": 5, "ours": 1}  # LeRobot: one call per row
    assert ours.with_format("arrow")[:].equals(theirs.with_format("arrow")[:])


def test_fast_image_stats_subsamples_mid_sized_frames_only_inside():
    from lerobot.datasets import compute_stats

    frame = np.zeros((3, 128, 128), np.uint8)
    # LeRobot keeps < 150 px whole
    assert compute_stats.auto_downsample_height_width(frame).shape == (
        3,
        128,
        128,
    )
    with W.fast_image_stats(), W.fast_image_stats():  # re-entrant: two recorders in one process
        assert compute_stats.auto_downsample_height_width(frame).shape == (3, 64, 64)
        assert compute_stats.auto_downsample_height_width(frame[:, :64, :64]).shape == (3, 64, 64)
    assert compute_stats.auto_downsample_height_width(frame).shape == (3, 128, 128)


def test_files_are_complete_right_after_a_save(ds):
    add_episode(ds)
    ds.save_episode()  # LeRobot alone: the data parquet stays open (no footer), the episode metadata is buffered
    first = parquets(ds.root)
    assert [f.parent.parent.name for f in first] == ["data"] and not readable(first[0])
    W.close_files_as_written(ds)
    add_episode(ds, seed=1)
    ds.save_episode()
    new = [f for f in parquets(ds.root) if f not in first]
    assert [f.parent.parent.name for f in new] == ["data", "episodes"] and all(readable(f) for f in new)


def test_set_episode_column_reaches_the_saved_episode(ds):
    add_episode(ds, n=3)
    W.set_episode_column(ds, "observation.recovery_steps", [[3], [2], [1]])
    with pytest.raises(ValueError, match="2 values for an episode of 3 frames"):
        W.set_episode_column(ds, "observation.recovery_steps", [[1], [2]])
    ds.save_episode()
    ds.finalize()
    col = pq.read_table(next(ds.root.glob("data/*/*.parquet")))["observation.recovery_steps"].to_pylist()
    assert col == [3.0, 2.0, 1.0]


@pytest.mark.parametrize(
    "patch, module, attr",
    [
        ("batched_embed_images", "lerobot.datasets.dataset_writer", "embed_images"),
        ("fast_image_stats", "lerobot.datasets.compute_stats", "auto_downsample_height_width"),
    ],
)
def test_module_patch_guards_name_themselves(monkeypatch, patch, module, attr):
    import importlib

    monkeypatch.setattr(importlib.import_module(module), attr, lambda img, *, new_arg=None: img)
    with (
        pytest.raises(C.LeRobotChanged, match=f"lerobot_compat.{patch}: .*{attr} now takes"),
        getattr(W, patch)(),
    ):
        pass


def test_writer_patch_guards_name_themselves(ds, monkeypatch):
    with monkeypatch.context() as m:
        m.delattr(type(ds.meta), "_close_writer")
        with pytest.raises(C.LeRobotChanged, match="close_files_as_written: .*_close_writer is missing"):
            W.close_files_as_written(ds)
    add_episode(ds, n=1)
    with monkeypatch.context() as m:
        m.setattr(ds.writer, "episode_buffer", None)
        with pytest.raises(C.LeRobotChanged, match="set_episode_column"):
            W.set_episode_column(ds, "observation.recovery_steps", [[1]])


def test_fast_png_writes_level_1_with_the_same_pixels(ds, tmp_path):
    from PIL import Image

    add_episode(ds, n=1, seed=3)
    slow = sorted((tmp_path / "ds" / "images").rglob("*.png"))[0]
    slow_bytes, slow_pixels = slow.read_bytes(), np.asarray(Image.open(slow))
    ds.clear_episode_buffer()
    W.fast_png(ds)
    add_episode(ds, n=1, seed=3)
    fast = sorted((tmp_path / "ds" / "images").rglob("*.png"))[0]
    assert zlib_level_bits(slow_bytes) == 2 and zlib_level_bits(fast.read_bytes()) == 0
    assert np.array_equal(np.asarray(Image.open(fast)), slow_pixels)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(ds.writer, "_save_image", lambda image, fpath: None)
        with pytest.raises(C.LeRobotChanged, match="fast_png: .*_save_image now takes"):
            W.fast_png(ds)


def test_importing_the_plugin_leaves_lerobot_alone_unless_asked():
    """The plugin's import (what every lerobot-* command runs) replaces none of LeRobot's functions; with
    READING_PATCHES_ENV=1 it installs the two reading patches, and nothing else."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(f"""
        import importlib, os
        import lerobot.scripts.lerobot_train as script
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.datasets import compute_stats, dataset_writer, factory
        from lerobot.datasets.dataset_reader import DatasetReader
        from lerobot.policies.pretrained import PreTrainedPolicy

        def lerobots():
            return [DatasetReader._query_hf_dataset, factory.make_train_eval_datasets, script.make_train_eval_datasets,
                    dataset_writer.embed_images, compute_stats.auto_downsample_height_width,
                    PreTrainedConfig._save_pretrained, PreTrainedPolicy._load_as_safetensor.__func__]

        own = lerobots()
        import lerobot_policy_lhi
        print(sum(a is not b for a, b in zip(own, lerobots())))
        os.environ[{R.READING_PATCHES_ENV!r}] = "1"
        importlib.reload(lerobot_policy_lhi)
        print([i for i, (a, b) in enumerate(zip(own, lerobots())) if a is not b])
    """)
    env = {k: v for k, v in os.environ.items() if k != R.READING_PATCHES_ENV}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split("\n")[:2] == ["0", "[0, 1, 2]"]  # opted in: the delta query, the train datasets


def test_delta_queries_read_only_their_column_and_return_lerobots_samples(tmp_path, monkeypatch):
    from lerobot.datasets.dataset_reader import DatasetReader

    monkeypatch.setattr(DatasetReader, "_query_hf_dataset", DatasetReader._query_hf_dataset)  # restored after
    R.column_delta_queries()
    assert DatasetReader._query_hf_dataset is R._query_by_column
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    root = two_camera_set(tmp_path)
    theirs, their_decodes = chunked(root, R.LEROBOTS_QUERY["fn"])
    ours, our_decodes = chunked(root, R._query_by_column)
    # LeRobot: both cameras of every chunk row too
    assert (their_decodes, our_decodes) == (
        9 * 2 * (1 + 3),
        9 * 2,
    )
    for a, b in zip(theirs, ours, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k], k
    # an episode's end is padded
    assert torch.equal(ours[4]["action_is_pad"], torch.tensor([False, True, True]))


def test_the_delta_query_patch_guards_itself(monkeypatch):
    from lerobot.datasets.dataset_reader import DatasetReader

    monkeypatch.setattr(DatasetReader, "_query_hf_dataset", lambda self, query_indices, extra=None: {})
    with pytest.raises(C.LeRobotChanged, match="column_delta_queries: .*_query_hf_dataset now takes"):
        R.column_delta_queries()


def test_stage2_training_batches_come_without_the_cameras_it_reads_from_its_table(tmp_path, monkeypatch):
    """lerobot-train's datasets lose exactly the cameras the policy's training never reads (stage 2, feature
    table); every other column is LeRobot's, sample for sample, and no image is decoded. Stage 1, stage 2 without
    the table and image transforms keep them."""
    from types import SimpleNamespace

    import lerobot.scripts.lerobot_train as script
    from lerobot.datasets import factory
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_lhi.policy.configuration_lhi import LHIConfig

    for module in (factory, script):  # restored after
        monkeypatch.setattr(module, "make_train_eval_datasets", module.make_train_eval_datasets)
    R.unread_training_images()  # what the plugin's import does inside lerobot-train, when asked to
    assert script.make_train_eval_datasets is R._train_eval_datasets is factory.make_train_eval_datasets
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    root = two_camera_set(tmp_path)
    cams = {"observation.images.left", "observation.images.right"}
    monkeypatch.setitem(
        R.LEROBOTS_TRAIN_EVAL,
        "fn",
        lambda cfg: (
            LeRobotDataset("local/compat", root=root),
            LeRobotDataset("local/compat", root=root, episodes=[1]),
        ),
    )

    def rows(policy, transforms=False):
        cfg = SimpleNamespace(
            policy=policy, dataset=SimpleNamespace(image_transforms=SimpleNamespace(enable=transforms))
        )
        with counting_decodes() as calls:
            train, held_out = R._train_eval_datasets(cfg)
            return (
                [train[i] for i in range(len(train))],
                [held_out[i] for i in range(len(held_out))],
                calls[0],
            )

    full, full_held, decoded = rows(LHIConfig(stage="insertion"))
    assert decoded == 2 * (9 + 4) and cams <= set(full[0]) and len(full_held) == 4
    lean, lean_held, decoded = rows(LHIConfig(stage="recovery", classifier="lstm"))
    assert decoded == 0 and not cams & set(lean[0]) and not cams & set(lean_held[0])
    for a, b in zip(full + full_held, lean + lean_held, strict=True):
        assert set(a) - set(b) == cams
        for k in b:
            assert torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k], k
    for kept in (
        rows(LHIConfig(stage="recovery", classifier="lstm", stage2_feature_cache=False)),
        rows(LHIConfig(stage="recovery"), transforms=True),
    ):
        assert kept[2] == 2 * (9 + 4) and cams <= set(kept[0][0])


def test_the_training_dataset_patch_guards_itself(monkeypatch):
    from lerobot.datasets import factory

    monkeypatch.setattr(factory, "make_train_eval_datasets", lambda cfg, extra=None: None)
    with pytest.raises(
        C.LeRobotChanged, match="unread_training_images: .*make_train_eval_datasets now takes"
    ):
        R.unread_training_images()


def test_the_hook_mixins_guard_themselves(monkeypatch):
    """An override of a private LeRobot hook that LeRobot renamed would never run: the mixins refuse to be used."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.pretrained import PreTrainedPolicy

    monkeypatch.setattr(PreTrainedConfig, "_save_pretrained", lambda self, save_directory, safe=True: None)
    with pytest.raises(C.LeRobotChanged, match="SavesSettings: .*_save_pretrained now takes"):
        type("Config", (H.SavesSettings, PreTrainedConfig), {})
    monkeypatch.delattr(PreTrainedPolicy, "_load_as_safetensor")
    with pytest.raises(C.LeRobotChanged, match="ChecksSafetensors: .*_load_as_safetensor is missing"):
        type(
            "Policy", (H.ChecksSafetensors, PreTrainedPolicy), {"config_class": PreTrainedConfig, "name": "x"}
        )
    with pytest.raises(C.LeRobotChanged, match="clear_action_queue: SimpleNamespace._queues"):
        H.clear_action_queue(__import__("types").SimpleNamespace())


def test_fast_cpu_bf16_is_false_without_torchs_private_checks(monkeypatch):
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported", raising=False)
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported", raising=False)
    assert H.fast_cpu_bf16() is False
