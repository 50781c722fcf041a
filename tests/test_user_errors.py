"""Every bad input gets one named error: exit code 2, a message naming the bad flag or file, no traceback, and
nothing on disk changed (no dataset folder created, nothing pre-existing touched, no MUJOCO_LOG.TXT)."""

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from lerobot_lhi import cli
from lerobot_lhi.errors import UserError
from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
from lerobot_lhi.recording.sources import make_env

REPO = Path(__file__).resolve().parents[1]
SIZE = 32  # small, and valid for the AV1 encoder (>= 25 px)
POLICY_SIZE = 48  # CNN² needs at least 40 px (36 fails inside its dummy forward)


def _tiny(root, storage="image", size=SIZE, steps=3, **kw) -> RecordConfig:
    return RecordConfig(
        mode="manual",
        episodes=1,
        progress=False,
        env=EnvOptions(image_size=size, max_episode_steps=steps, **kw),
        dataset=DatasetOptions(repo_id="local/tiny", root=str(root), storage=storage),
    )


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A small world of inputs: a good dataset, one with a garbage info.json, good and broken checkpoints."""
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_lhi.policy.configuration_lhi import LEFT, RIGHT, LHIConfig
    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    base = tmp_path_factory.mktemp("inputs")
    record(_tiny(base / "ds"))
    shutil.copytree(base / "ds", base / "garbage_info")
    (base / "garbage_info" / "meta" / "info.json").write_text("{not json")
    img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, POLICY_SIZE, POLICY_SIZE))
    cfg = LHIConfig(
        input_features={LEFT: img, RIGHT: img},
        device="cpu",
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))},
    )
    LHIPolicy(cfg).save_pretrained(base / "ckpt")
    shutil.copytree(base / "ckpt", base / "truncated")
    weights = base / "truncated" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    shutil.copytree(base / "ckpt", base / "garbage_config")
    (base / "garbage_config" / "config.json").write_text("garbage")
    # a checkpoint's config.json edited by hand: a field gone, a value no LHI config has, a type nobody installed
    config = json.loads((base / "ckpt" / "config.json").read_text())
    for name, edit in (
        ("no_extractor", lambda c: c.pop("extractor")),
        ("bad_value", lambda c: c.update(extractor="resnet9000")),
        ("unknown_type", lambda c: c.update(type="nosuch")),
    ):
        shutil.copytree(base / "ckpt", base / name)
        edited = dict(config)
        edit(edited)
        (base / name / "config.json").write_text(json.dumps(edited))
    return base


def _snapshot(root: Path) -> dict:
    return {
        p.relative_to(root).as_posix(): hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        for p in sorted(root.rglob("*"))
    }


CASES = [
    # record: every option is checked before anything is created
    ("record --env.image_size=16", "--env.image_size: got 16; expected at least 25 px with the AV1 encoder"),
    ("record --env.image_size=0", "--env.image_size: got 0"),
    ("record --env.image_size=200", "render_size"),
    ("record --dataset.vcodec=h264 --env.image_size=33", "an even size with --dataset.vcodec=h264"),
    ("record --seed=-1", "--seed: got -1"),
    ("record --seed=" + "9" * 400, "--seed: got 999"),
    ("record --episodes=0", "--episodes: got 0"),
    ("record --episodes=abc", "`episodes`: Couldn't parse 'abc'"),
    ("record --env.lighting=foo", "--env.lighting: got 'foo'; expected one of curtain"),
    ("record --env.condition=space", "--env.condition: got 'space'; expected one of lab, room"),
    ("record --mode=foo", "--mode: got 'foo'"),
    ("record --lhi_trigger=never", "--lhi_trigger: got 'never'"),
    ("record --env.max_episode_steps=0", "--env.max_episode_steps: got 0"),
    (
        "record --noise.amplitude_min_deg=30 --noise.amplitude_max_deg=5",
        "--noise.amplitude_min_deg=30.0 is above --noise.amplitude_max_deg=5.0",
    ),
    ("record --noise.length_min=0", "--noise.length_min: got 0"),
    ('record --env.kwargs={{"bogus":1}}', "--env.kwargs: got ['bogus']"),
    ('record --env.kwargs={{"render_size":"big"}}', "--env.kwargs render_size: got 'big'"),
    ("record --dataset.vcodec=xyz", "--dataset.vcodec: got 'xyz'"),
    ("record --dataset.repo_id=a/b/c", "--dataset.repo_id: got 'a/b/c'"),
    ("record --mode=lhi --policy.path={in}/garbage_config", "garbage_config/config.json) is not valid JSON"),
    ("record --mode=lhi --policy.path={in}/truncated", "truncated/model.safetensors is unreadable"),
    ("record --mode=lhi --policy.path={in}/ckpt --policy.device=gpu", "--policy.device: got 'gpu'"),
    ("record --mode=lhi --policy.path={in}/ckpt --policy.threads=0", "--policy.threads: got 0"),
    # a checkpoint's own config.json is named, not a --policy.* flag nobody passed
    (
        "record --mode=lhi --policy.path={in}/no_extractor",
        "no_extractor/config.json is a 'lhi' config without extractor",
    ),
    (
        "record --mode=lhi --policy.path={in}/bad_value",
        "bad_value/config.json: extractor: got 'resnet9000'",
    ),
    (
        "record --mode=lhi --policy.path={in}/unknown_type",
        "unknown_type/config.json names the policy type 'nosuch'",
    ),
    (
        "validate --run_dir={in}/no_extractor --dataset_root={in}/ds",
        "config.json is a 'lhi' config without extractor",
    ),
    (
        "validate --run_dir={in}/bad_value --dataset_root={in}/ds",
        "config.json: extractor: got 'resnet9000'",
    ),
    ("record --dataset.root={in}/ds", "already exists; pass --resume=true"),
    (
        "record --resume=true --dataset.root={in}/garbage_info",
        "garbage_info/meta/info.json) is not valid JSON",
    ),
    ("record --resume=true --dataset.root={out}/missing", "does not exist; nothing to resume"),
    # render
    ("render --size=0", "--size: got 0"),
    ("render --lighting=foo", "--lighting: got 'foo'"),
    ("render --operator=me", "--operator: got 'me'"),
    ("render --condition=space", "--condition: got 'space'"),
    # push
    ("push --repo_id=not_a_valid_id!! --root={in}/ds --dry_run=true", "--repo_id: got 'not_a_valid_id!!'"),
    ("push --repo_id=a/b/c --root={in}/ds --dry_run=true", "--repo_id: got 'a/b/c'"),
    ("push --repo_id=a/b --root={in}/ds --dry_run=true --mode=foo", "--mode: got 'foo'"),
    (
        "push --repo_id=a/b --root={in}/garbage_info --dry_run=true",
        "garbage_info/meta/info.json) is not valid JSON",
    ),
    ("push --repo_id=a/b --root={out}/missing --dry_run=true", "missing is not a LeRobot dataset"),
    # validate
    ("validate --run_dir={in}/truncated --dataset_root={in}/ds", "truncated/model.safetensors is unreadable"),
    ("validate --run_dir={in}/garbage_config --dataset_root={in}/ds", "config.json) is not valid JSON"),
    ("validate --run_dir={in}/ckpt --dataset_root={in}/garbage_info", "meta/info.json) is not valid JSON"),
    (
        "validate --run_dir={in}/ckpt --dataset_root={in}/ds --episodes=[7]",
        "--episodes: got [7]; expected episode",
    ),
    ("validate --run_dir={out} --dataset_root={in}/ds", "holds no checkpoints"),
    # reproduce
    (
        "reproduce --preset=foo",
        "--preset: got 'foo'; expected one of micro, quick, standard, full, long, paper, budget",
    ),
    ("reproduce --seed=-1", "--seed: got -1"),
    ("reproduce --device=gpu", "--device: got 'gpu'"),
    (
        "reproduce --preset=micro --only=nosuchstep --output_dir={out}/rep",
        "--only: got 'nosuchstep'",
    ),  # no folder left
]


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"image_size": 0}, "image_size: got 0"),
        ({"image_size": 200}, "image_size: got 200; expected an integer in [1, 128]"),
        ({"condition": "garage"}, "condition: got 'garage'"),
    ],
)
def test_the_env_and_its_lerobot_config_name_a_bad_size_or_condition(kwargs, message):
    """The gym env (and lerobot-eval's --env.*, parsed into WireInsertionEnvConfig) refuse before MuJoCo renders."""
    from lerobot_lhi.env.gym_env import WireInsertionEnv
    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig

    with pytest.raises(UserError, match=re.escape(message)):
        WireInsertionEnv(**kwargs)
    with pytest.raises(UserError, match=re.escape("--env." + message)):
        WireInsertionEnvConfig(**kwargs)


@pytest.mark.parametrize("line,message", CASES, ids=[c[0].split(" --")[0] + ": " + c[1][:40] for c in CASES])
def test_bad_input_is_one_named_error_and_changes_nothing(
    line, message, files, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)  # a MUJOCO_LOG.TXT or a stray default output would land here
    monkeypatch.delenv("LEROBOT_LHI_DEBUG", raising=False)
    argv = [a.format(**{"in": files, "out": tmp_path}) for a in line.split(" ")]
    if argv[0] in ("record", "render") and not any(
        a.startswith(("--dataset.root", "--output")) for a in argv
    ):
        argv.append(
            f"--dataset.root={tmp_path}/new/ds" if argv[0] == "record" else f"--output={tmp_path}/r/e.mp4"
        )
    before = _snapshot(files)
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    assert message in err, err
    assert err.startswith(f"lerobot-lhi {argv[0]}: error: ") and "Traceback" not in err
    assert "--policy." not in err or "--policy." in line  # no flag the user did not pass
    assert _snapshot(files) == before
    assert sorted(os.listdir(tmp_path)) == []


def test_installed_console_script_exits_0_on_success(tmp_path):
    """The script pip installs exits with main()'s return value: a command that worked must exit 0 (record's
    own main returns its Summary)."""
    exe = Path(sys.executable).parent / "lerobot-lhi"
    env = {**os.environ, "PYTHONPATH": str(REPO), "HF_HUB_OFFLINE": "1"}
    out = subprocess.run(
        [
            str(exe),
            "record",
            "--episodes=1",
            f"--env.image_size={SIZE}",
            "--env.max_episode_steps=3",
            "--dataset.storage=image",
            f"--dataset.root={tmp_path / 'ds'}",
            "--progress=false",
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "recorded 1 manual episodes" in out.stdout


def test_record_removes_what_it_created_when_no_episode_is_saved(tmp_path, monkeypatch):
    """A failure (or Ctrl-C) before the first episode is committed leaves no folder behind, parents included."""
    from lerobot_lhi.recording import episode

    def fail(*args, **kwargs):
        raise RuntimeError("simulated failure inside the first episode")

    monkeypatch.setattr(episode, "record_episode", fail)
    root = tmp_path / "a" / "b" / "ds"
    with pytest.raises(RuntimeError, match="simulated"):
        record(_tiny(root))
    assert not (tmp_path / "a").exists()

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(episode, "record_episode", interrupt)
    s = record(_tiny(root))
    assert s.interrupted and s.dataset_episodes == 0 and not (tmp_path / "a").exists()


def test_user_limits_are_honoured(tmp_path):
    """--env.max_episode_steps sets the TimeLimit; the failure it ends an episode with is named."""
    env = make_env(_tiny(tmp_path / "x", steps=400))
    assert env.spec.max_episode_steps == 400
    env.close()
    s = record(_tiny(tmp_path / "ds", steps=5))
    assert s.per_episode[0]["frames"] == 5 and s.per_episode[0]["failure"] == "timeout"


def test_smallest_av1_size_and_render_size_kwarg_record(tmp_path):
    """25 px is the smallest frame libsvtav1 encodes (24 px dies with SIGFPE, so it is refused up front); the
    --env.kwargs example of the help works."""
    import draccus
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    parsed = draccus.parse(RecordConfig, args=['--env.kwargs={"render_size": 128}'])  # the help's own example
    assert parsed.env.kwargs == {"render_size": 128}
    s = record(_tiny(tmp_path / "ds", storage="video", size=25, kwargs={"render_size": 50}))
    ds = LeRobotDataset("local/tiny", root=tmp_path / "ds", video_backend="pyav")
    assert s.dataset_episodes == 1 and ds[len(ds) - 1]["observation.images.left"].shape == (3, 25, 25)
    with pytest.raises(UserError, match="at least 25 px"):
        _tiny(tmp_path / "no", storage="video", size=24)


# --- a kill -9 before the first episode is saved: the folder it leaves behind -------------------------------
KILL = textwrap.dedent("""
    import os, signal, sys
    from lerobot.datasets import dataset_metadata
    from lerobot_lhi.recording import episode
    from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record

    def write_info_then_die(info, root):  # LeRobot writes info.json in place: killed right after opening it
        (root / "meta").mkdir(parents=True, exist_ok=True)
        open(root / "meta" / "info.json", "w").close()
        os.kill(os.getpid(), signal.SIGKILL)

    def die(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGKILL)

    if sys.argv[2] == "creation":
        dataset_metadata.write_info = write_info_then_die
    else:
        episode.record_episode = die
    record(RecordConfig(episodes=1, progress=False, env=EnvOptions(image_size=32, max_episode_steps=3),
                        dataset=DatasetOptions(repo_id="local/tiny", root=sys.argv[1], storage="video")))
""")


@pytest.mark.parametrize(
    "moment,reason",
    [("creation", "meta/info.json is empty"), ("first_episode", "meta/info.json counts 0 episodes")],
)
def test_kill_before_the_first_episode_is_named_and_resume_starts_over(moment, reason, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "ds"
    env = {**os.environ, "PYTHONPATH": str(REPO), "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", KILL, str(root), moment],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    if moment == "creation":
        # the state a real kill at that instant leaves
        assert (root / "meta" / "info.json").stat().st_size == 0
    before = _snapshot(root)
    with pytest.raises(SystemExit) as exc:
        cli.main(["record", "--progress=false", f"--dataset.root={root}", "--env.image_size=32"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "Traceback" not in err
    assert f"holds no recorded episode ({reason}): left by a recording killed" in err
    assert "Pass --resume=true to start it over" in err and f"rm -r {root}" in err
    assert _snapshot(root) == before
    s = record(RecordConfig(**{**_tiny(root, storage="video").__dict__, "resume": True}))
    assert s.dataset_episodes == 1
    assert LeRobotDataset("local/tiny", root=root, video_backend="pyav").meta.total_episodes == 1


# --- the env's action / option contract ---------------------------------------------------------------------
BAD_ACTIONS = [
    ["1", "2", "3"],
    "123",
    [1 + 0j, 0, 0],
    np.array([1 + 0j, 0, 0]),
    [True, 0, 0],
    np.array([True, False, True]),
    {"x": 1},
    [10**400, 0, 0],
    10**400,
    None,
    [1, [2], 3],
    [np.nan, 0, 0],
    [0, np.inf, 0],
    np.zeros(4),
    np.zeros((1, 3)),
]


@pytest.fixture(scope="module")
def env():
    from lerobot_lhi.env.gym_env import WireInsertionEnv

    e = WireInsertionEnv(render_images=False)
    yield e
    e.close()


@pytest.mark.parametrize("action", BAD_ACTIONS, ids=[repr(a)[:30] for a in BAD_ACTIONS])
def test_bad_action_raises_value_error_before_physics(env, action):
    env.reset(seed=0)
    t, pos = env.world.data.time, env.world.gripper_pos().copy()
    with pytest.raises(ValueError, match="action"):
        env.step(action)
    assert env.world.data.time == t and np.array_equal(env.world.gripper_pos(), pos)
    env.step([1, 2.0, np.float32(3)])  # still usable; ints, floats and numpy scalars are fine


BAD_OPTIONS = [
    {"start_mm": [np.nan, 0, 0]},
    {"start_mm": [1e9, 0, 0]},
    {"start_mm": [-50, 0]},
    {"start_mm": ["-50", 0, 0]},
    {"theta_deg": 45.0},
    {"theta_deg": np.inf},
    {"theta_deg": True},
    {"grasp_offset_mm": (6.0, 0.0)},
    {"grasp_offset_mm": 1.0},
    {"lighting": "foo"},
    "start_mm",
    {"tilt_deg": (10.0, 0.0)},
    {"reach_mm": np.nan},
    {"block_offset_mm": (0.0, 0.0, 5.0)},
    {"tip_load_n": (1.0, 0.0, 0.0)},
    {"tip_load_n": "0.003"},
]


@pytest.mark.parametrize("options", BAD_OPTIONS, ids=[repr(o)[:30] for o in BAD_OPTIONS])
def test_bad_reset_option_is_refused_before_mujoco(env, options, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env.reset(seed=3)
    pos = env.world.gripper_pos().copy()
    key = next(iter(options)) if isinstance(options, dict) else "options"
    with pytest.raises(ValueError, match=key):
        env.reset(seed=4, options=options)
    assert np.array_equal(env.world.gripper_pos(), pos)  # the refused reset changed nothing
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    obs, _ = env.reset(
        seed=4, options={"start_mm": (-50.5, 0.0, 0.0), "theta_deg": 30.0, "lighting": "night"}
    )
    np.testing.assert_allclose(obs["agent_pos"], [-50.5, 0, 0], atol=1e-4)
    assert env.observation_space["agent_pos"].contains(obs["agent_pos"])


# --- the policy's inputs ------------------------------------------------------------------------------------
def test_policy_names_both_image_sizes_and_a_truncated_checkpoint(files):
    import torch
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_lhi.policy.configuration_lhi import LEFT, RIGHT, LHIConfig
    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    policy = LHIPolicy.from_pretrained(str(files / "ckpt"))
    n = POLICY_SIZE
    ok = {k: torch.rand(1, 3, n, n) for k in ("observation.images.left", "observation.images.right")}
    assert policy.select_action(ok).shape == (1, 3)
    bigger = {k: torch.rand(1, 3, 64, 64) for k in ok}
    named = rf"input 'observation.images.left': got \(1, 3, 64, 64\); expected \(\.\.\., 3, {n}, {n}\).*image_size={n}"
    with pytest.raises(UserError, match=named):
        policy.select_action(bigger)
    with pytest.raises(UserError, match="truncated/model.safetensors is unreadable"):
        LHIPolicy.from_pretrained(str(files / "truncated"))
    small = PolicyFeature(type=FeatureType.VISUAL, shape=(3, 24, 24))
    with pytest.raises(UserError, match="24x24 images are too small for the 'cnn2' extractor"):
        LHIPolicy(
            LHIConfig(
                input_features={LEFT: small, RIGHT: small},
                device="cpu",
                output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))},
            )
        )


# --- the policy's config ------------------------------------------------------------------------------------
BAD_POLICY_FIELDS = [
    ("stage", "both"),
    ("extractor", "resnet"),
    ("classifier", "gru"),
    ("reference_mode", "sum"),
    ("cnn2_merge", "max"),
    ("cnn_pool", "avg"),
    ("cache_video_backend", "ffmpeg"),
    ("use_amp", "sometimes"),
    ("lstm_window", 0),
    ("feature_dim", 0),
    ("cnn2_kernel", 2.5),
    ("action_hidden_dim", -1),
    ("classifier_hidden_dim", 0),
    ("lstm_hidden_dim", 0),
    ("step_hidden_dim", 0),
    ("cache_batch_size", 0),
    ("min_recovery_steps", -1),
    ("recovery_threshold", 1.0),
    ("recovery_threshold", 0.0),
    ("recovery_threshold", float("nan")),
    ("v_max", 0.0),
    ("recovery_steps_scale", -20.0),
    ("pos_weight", 0.0),
    ("max_pos_weight", 0.5),
    ("recovery_loss_weight", -1.0),
    ("classifier_loss_weight", float("inf")),
    ("step_loss_weight", -0.1),
    ("image_offset", float("nan")),
    ("cnn2_channels", ()),
    ("cnn2_strides", (2, 0, 1)),
    ("cnn2_head_channels", (128, "64")),
    ("cnn2_scales", (1, 2, 5)),
    ("cnn_channels", (32, 32)),
    ("cnn_kernels", (5, 3, 3)),
    ("cnn_strides", (2, 1, 2, 1, 2)),
    ("n_obs_steps", 2),
]


@pytest.mark.parametrize("name,value", BAD_POLICY_FIELDS, ids=[f"{n}={v!r}" for n, v in BAD_POLICY_FIELDS])
def test_a_bad_policy_field_is_a_user_error_naming_it(name, value):
    """Checked when the config is built: recovery_threshold=1.0 used to reach a ZeroDivisionError in stage-2
    training, a bad cnn2_merge / cnn_pool the extractor's constructor."""
    from lerobot_lhi.policy.configuration_lhi import LHIConfig

    with pytest.raises(UserError, match=rf"--policy\.{name}\b"):
        LHIConfig(device="cpu", **{name: value})


def test_a_bad_policy_flag_is_named_through_draccus():
    """lerobot-train parses --policy.* with draccus, which wraps the config's error: the CLI still finds it."""
    from dataclasses import dataclass, field

    import draccus
    from lerobot.configs.policies import PreTrainedConfig

    import lerobot_lhi.policy.configuration_lhi  # noqa: F401  (registers --policy.type=lhi)
    from lerobot_lhi.errors import user_error

    @dataclass
    class Cli:
        policy: PreTrainedConfig = field(default_factory=lambda: PreTrainedConfig.get_choice_class("lhi")())

    with pytest.raises(Exception) as exc:
        draccus.parse(Cli, args=["--policy.type=lhi", "--policy.device=cpu", "--policy.recovery_threshold=1"])
    assert str(user_error(exc.value)).startswith("--policy.recovery_threshold: got 1")


def test_every_policy_field_is_documented():
    """LHIConfig's docstring (its Args:, like LeRobot's ACTConfig) names every field the class adds."""
    import re

    from lerobot_lhi.policy.configuration_lhi import LHIConfig

    documented = set(re.findall(r"^ {8}(\w+): ", LHIConfig.__doc__.split("Args:", 1)[1], re.M))
    assert documented == set(LHIConfig.__annotations__) - {"_settings"}
