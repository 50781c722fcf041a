"""A wheel works without the source tree: it holds every package and the dataset-card templates, and an install
of it renders the real card (no checkout, no editable install on the path)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from policy_fixtures import make_dataset  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BUILD_INPUTS = (
    "pyproject.toml",
    "README.md",
    "LICENSE",
    "lerobot_lhi",
    "lerobot_policy_lhi",
    "datasets_cards",
    "policies",
    "envs",
)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a clean copy: an in-tree build/ could carry stale modules into the wheel
    src.mkdir()
    for name in BUILD_INPUTS:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(REPO / name, src / name)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
            "-w",
            str(tmp / "dist"),
            str(src),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return next((tmp / "dist").glob("lerobot_policy_lhi-*.whl"))


def test_wheel_holds_every_package_and_the_card_templates(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = {
        p.parent.relative_to(REPO).as_posix()
        for top in ("lerobot_lhi", "lerobot_policy_lhi")
        for p in (REPO / top).rglob("__init__.py")
    }
    missing = sorted(p.replace("/", ".") for p in packages if f"{p}/__init__.py" not in names)
    assert not missing, f"add {missing} to [tool.setuptools] packages in pyproject.toml"
    cards = {p.name for p in (REPO / "datasets_cards").glob("*.md")}
    assert cards and {f"lerobot_lhi/datasets_cards/{c}" for c in cards} <= names
    assert "lerobot_lhi/scene/assets/wire_insertion.xml" in names
    for folder in ("policies", "envs"):  # the configs a non-editable install passes to --config_path
        configs = {p.name for p in (REPO / folder).glob("*.json")}
        assert configs and {f"lerobot_lhi/{folder}/{c}" for c in configs} <= names, folder


def test_wheel_carries_the_licence(wheel):
    """Apache-2.0 as LeRobot: the metadata names it and the full text travels in the wheel."""
    with zipfile.ZipFile(wheel) as z:
        info = next(n.rsplit("/", 1)[0] for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        meta = z.read(f"{info}/METADATA").decode().splitlines()
        text = z.read(f"{info}/licenses/LICENSE").decode()
    assert "License: Apache-2.0" in meta
    assert "Classifier: License :: OSI Approved :: Apache Software License" in meta
    assert text == (REPO / "LICENSE").read_text()
    assert text.split()[:5] == ["Apache", "License", "Version", "2.0,", "January"]


def test_package_data_lists_only_files_that_exist():
    """Every package-data pattern matches a file of the source tree (a listed py.typed that is not there, say)."""
    import tomllib

    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs = setuptools.get("package-dir", {})
    unmatched = [
        f"{pkg}: {pattern}"
        for pkg, patterns in setuptools["package-data"].items()
        for pattern in patterns
        if not any((REPO / dirs.get(pkg, pkg.replace(".", "/"))).glob(pattern))
    ]
    assert not unmatched, f"listed in [tool.setuptools.package-data] but absent: {unmatched}"


def test_installed_wheel_renders_the_real_card(wheel, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    site = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            "--target",
            str(site),
            str(wheel),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    data = make_dataset(tmp_path / "manual", n_episodes=1, ep_len=3).root
    code = (
        "import sys, lerobot_lhi\n"
        "from lerobot_lhi.recording.hub import cards_dir, render_card_description\n"
        "print(lerobot_lhi.__file__)\n"
        "print(cards_dir())\n"
        "from lerobot_lhi.experiments.peers import peer_policy_args\n"
        "print(peer_policy_args('act', 64, 300)[0])\n"
        f"print(render_card_description({str(data)!r}, 'you/wire_manual', 'manual'))\n"
    )
    # -S: no site hooks, so neither the editable install's finder nor any .pth can reach the source tree
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = os.pathsep.join([str(site), sysconfig.get_paths()["purelib"]])
    out = subprocess.run(
        [sys.executable, "-S", "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    module, cards, peer, card = out.stdout.split("\n", 3)
    assert Path(module).is_relative_to(site) and Path(cards) == site / "lerobot_lhi" / "datasets_cards"
    assert peer == "--use_policy_training_preset=false"  # the peer's config read from the wheel's policies/
    assert "manual demonstrations (you/wire_manual)" in card and "## The scene (simulated, MuJoCo)" in card
    assert "$" + "repo_id" not in card
