"""`lerobot-lhi`: the dispatcher, and the installed console script run as a user would."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_lhi import cli
from lerobot_lhi.errors import UserError, user_error

REPO = Path(__file__).resolve().parents[1]
# the executable pyproject.toml's [project.scripts] installed next to this interpreter
EXE = Path(sys.executable).parent / "lerobot-lhi"


def test_help_lists_every_command(capsys):
    cli.main(["--help"])
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


def test_unknown_command_is_named(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["bogus"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown command 'bogus'" in err and "validate" in err


def test_user_error_is_one_line_and_debug_shows_the_traceback(monkeypatch, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["reproduce", "--preset=foo"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert (
        err.strip()
        == "lerobot-lhi reproduce: error: --preset: got 'foo'; expected one of micro, quick, standard, full, long, paper, budget, robust"
    )
    # --debug: the exception propagates with its traceback (draccus wraps a config's UserError: it is the cause)
    monkeypatch.setenv("LEROBOT_LHI_DEBUG", "")
    with pytest.raises(Exception) as exc:
        cli.main(["--debug", "reproduce", "--preset=foo"])
    assert isinstance(user_error(exc.value), UserError) and "--preset" in str(user_error(exc.value))
    monkeypatch.setenv("LEROBOT_LHI_DEBUG", "1")
    with pytest.raises(Exception) as exc:
        cli.main(["reproduce", "--preset=foo"])
    assert isinstance(user_error(exc.value), UserError)


def test_a_bug_keeps_its_traceback(monkeypatch):
    from lerobot_lhi.experiments import reproduce

    def broken(argv):
        raise KeyError("a bug, not a user's mistake")

    monkeypatch.setattr(reproduce, "main", broken)
    with pytest.raises(KeyError):
        cli.main(["reproduce"])


@pytest.mark.parametrize(
    "command,words",
    [
        (
            "reproduce",
            [
                "micro",
                "quick",
                "standard",
                "full",
                "long",
                "budget",
                "robust",
                "paper",
                "--seed",
                "--device",
                "cuda",
                "--output_dir",
            ],
        ),
        ("validate", ["--run_dir", "--dataset_root", "--episodes", "--eval_split", "--device"]),
        ("render", ["--operator", "blind", "--lighting", "night", "--size"]),
        ("push", ["--repo_id", "--root", "--dry_run", "--private"]),
    ],
)
def test_every_option_says_what_it_does(command, words, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert f"usage: lerobot-lhi {command}" in out
    for w in words:
        assert w in out, w
    # no bare option: every line "--name type" is followed by a description before its "(default: ...)"
    assert " --seed int            (default" not in out and "--device str          (default" not in out


def test_console_script_is_installed(tmp_path):
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "HF_HUB_OFFLINE": "1",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
    }
    assert EXE.exists(), f"{EXE}: pip install -e . installs the lerobot-lhi console script"
    out = subprocess.run(
        [str(EXE), "reproduce", "--help"], capture_output=True, text=True, env=env, cwd=tmp_path
    )
    assert out.returncode == 0 and "micro" in out.stdout and "paper" in out.stdout
    root = tmp_path / "data" / "x16"
    bad = subprocess.run(
        [str(EXE), "record", "--episodes=1", f"--dataset.root={root}", "--env.image_size=16"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    assert bad.returncode == 2, bad.stderr
    assert "Traceback" not in bad.stderr and "--env.image_size: got 16" in bad.stderr
    assert not (tmp_path / "data").exists() and sorted(os.listdir(tmp_path)) == []
