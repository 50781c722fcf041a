import contextlib
import subprocess

import pytest


@contextlib.contextmanager
def tmpfs(folder, size: str):
    """A tmpfs of ``size`` (``"3m"``) mounted on ``folder`` for the block (needs root and a kernel that lets this
    process mount one; the test skips otherwise), unmounted after it."""
    folder.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], capture_output=True, text=True
    )
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip() or r.returncode})")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


@pytest.fixture(autouse=True, scope="session")
def _datasets_cache_in_tmp(tmp_path_factory):
    """`datasets` (LeRobotDataset's reader) caches Arrow files and locks: keep them under pytest's tmp."""
    import datasets.config

    old = datasets.config.HF_DATASETS_CACHE
    datasets.config.HF_DATASETS_CACHE = tmp_path_factory.mktemp("hf_datasets_cache")
    yield
    datasets.config.HF_DATASETS_CACHE = old


# `make test` runs the suite in two pytest-xdist workers, one module per worker at a time (--dist loadfile); the
# end-to-end module is by far the longest (the micro pipeline: 40 steps, each a fresh lerobot-train / lerobot-eval
# process), so it goes first and the other worker takes every other module beside it
LONGEST_FIRST = ("test_reproduce_micro.py",)


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: item.path.name not in LONGEST_FIRST)  # stable: the rest keep their order
