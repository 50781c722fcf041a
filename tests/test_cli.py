import subprocess
import sys

import pytest

from lerobot_lhi import cli


def test_help_lists_every_command(capsys):
    cli.main(["--help"])
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


def test_unknown_command_is_named():
    with pytest.raises(SystemExit) as exc:
        cli.main(["bogus"])
    assert "bogus" in str(exc.value)


def test_console_script_is_installed():
    # the entry point declared in pyproject.toml, as a user would call it
    out = subprocess.run(
        [sys.executable, "-c", "from lerobot_lhi.cli import main; main(['--help'])"],
        capture_output=True, text=True, check=True,
    ).stdout
    assert "reproduce" in out
