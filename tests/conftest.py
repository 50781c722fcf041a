import pytest


@pytest.fixture(autouse=True, scope="session")
def _datasets_cache_in_tmp(tmp_path_factory):
    """`datasets` (LeRobotDataset's reader) caches Arrow files and locks: keep them under pytest's tmp."""
    import datasets.config

    old = datasets.config.HF_DATASETS_CACHE
    datasets.config.HF_DATASETS_CACHE = tmp_path_factory.mktemp("hf_datasets_cache")
    yield
    datasets.config.HF_DATASETS_CACHE = old
