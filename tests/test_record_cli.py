"""`lerobot-lhi record` CLI: --help lists every option with its default; bad input fails with a clear message."""

import pytest

from lerobot_lhi.cli import main as cli_main
from lerobot_lhi.recording.record import main


def test_help_lists_options_with_defaults(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for opt in (
        "--mode",
        "--episodes",
        "--seed",
        "--resume",
        "--operator",
        "--lhi_trigger",
        "--dataset.repo_id",
        "--dataset.root",
        "--dataset.storage",
        "--dataset.push_to_hub",
        "--env.image_size",
        "--env.lighting",
        "--env.reference_images",
        "--policy.path",
        "--policy.device",
        "--noise.enable",
        "--noise.amplitude_max_deg",
        "--noise.p_occurrence",
        "--noise.length_max",
        "--teleop.type",
    ):
        assert opt in out, opt
    assert "(default: manual)" in out and "keyboard_ee" in out


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--mode=auto"], "--mode: got 'auto'; expected one of manual, lhi"),
        (["--dataset.storage=gif"], "--dataset.storage: got 'gif'; expected one of video, image"),
        (["--mode=lhi", "--dataset.root={root}/new"], "needs the weak model: --policy.path"),
        (["--dataset.root={root}"], "already exists; pass --resume=true"),
        (["--resume=true", "--dataset.root={root}/missing"], "does not exist; nothing to resume"),
    ],
)
def test_bad_input_is_a_clear_error(tmp_path, capsys, args, msg):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "keep.txt").write_text("untouched")
    args = [a.format(root=tmp_path) for a in args]
    with pytest.raises(SystemExit) as e:
        cli_main(["record", "--progress=false", *args])
    assert e.value.code == 2
    assert msg in capsys.readouterr().err
    assert (tmp_path / "meta" / "keep.txt").read_text() == "untouched"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["meta"]
