"""A small LeRobot image dataset to patch and the probes the compat tests read it with (tests/test_lerobot_compat.py:
what each patch does; tests/test_compat_upstream.py: what LeRobot still does that each patch works around)."""

from __future__ import annotations

import contextlib

import numpy as np
import pyarrow.parquet as pq

FEATURES = {
    "observation.images.left": {
        "dtype": "image",
        "shape": (32, 32, 3),
        "names": ["height", "width", "channels"],
    },
    "observation.recovery_steps": {"dtype": "float32", "shape": (1,), "names": None},
}


def writable_dataset(tmp_path, monkeypatch):
    """A LeRobotDataset in write mode with one PNG camera, one file per episode (a fixture: ``ds``)."""
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    d = LeRobotDataset.create(
        "local/compat",
        fps=20,
        features=FEATURES,
        root=tmp_path / "ds",
        use_videos=False,
        data_files_size_in_mb=1e-6,
    )
    yield d
    d.finalize()


def add_episode(d, n=4, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        d.add_frame(
            {
                "observation.images.left": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                "observation.recovery_steps": np.zeros(1, np.float32),
                "task": "t",
            }
        )


def readable(path) -> bool:
    try:
        pq.read_table(path)
        return True
    except Exception:  # noqa: BLE001  (pyarrow: "Parquet magic bytes not found in footer")
        return False


def parquets(root):
    return sorted(root.glob("data/*/*.parquet")) + sorted(root.glob("meta/episodes/*/*.parquet"))


def zlib_level_bits(png: bytes) -> int:
    """FLEVEL of the first IDAT chunk's zlib header (0: fastest, as level 1 writes; 2: default, as level 6)."""
    i = png.index(b"IDAT") + 4
    return png[i + 1] >> 6


@contextlib.contextmanager
def counting_decodes():
    """Inside: every image ``datasets`` decodes is counted in the yielded one-item list."""
    from unittest import mock

    import datasets

    decode, calls = datasets.Image.decode_example, [0]

    def counting(self, *a, **k):
        calls[0] += 1
        return decode(self, *a, **k)

    with mock.patch.object(datasets.Image, "decode_example", counting):
        yield calls


def chunked(root, query):
    """Every sample of the image dataset at ``root`` with a 3-step action chunk, read with ``query`` as LeRobot's
    delta query, and how many images were decoded for them."""
    from unittest import mock

    from lerobot.datasets.dataset_reader import DatasetReader
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    with mock.patch.object(DatasetReader, "_query_hf_dataset", query), counting_decodes() as calls:
        d = LeRobotDataset("local/compat", root=root, delta_timestamps={"action": [0, 0.05, 0.1]})
        items = [d[i] for i in range(len(d))]
    return items, calls[0]


def two_camera_set(tmp_path):
    """A 2-episode image dataset with two PNG cameras, as the recorder writes them."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {
        **FEATURES,
        "observation.images.right": FEATURES["observation.images.left"],
        "action": {"dtype": "float32", "shape": (3,), "names": None},
    }
    d = LeRobotDataset.create("local/compat", fps=20, features=feats, root=tmp_path / "ds", use_videos=False)
    rng = np.random.default_rng(0)
    for n in (5, 4):
        for _ in range(n):
            d.add_frame(
                {k: rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for k in feats if "images" in k}
                | {
                    "observation.recovery_steps": np.zeros(1, np.float32),
                    "task": "t",
                    "action": rng.normal(size=3).astype(np.float32),
                }
            )
        d.save_episode()
    d.finalize()
    return d.root
