"""The robot path: `lerobot-lhi record --robot.type=lhi_sim_wire --teleop.type=lhi_sim_oracle` writes the same
dataset, frame for frame, as the env path with the same seeds (manual and LHI); the sim robot under LeRobot's
factories; and (slow) record -> lerobot-train -> lerobot-rollout with our policy on the sim robot."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.record import main as record_main

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
COMMON = ["--episodes=2", "--seed=7", "--dataset.storage=image", "--progress=false"]


def _frames(root: Path) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/x", root=root)
    keys = [k for k in ds.meta.features if k not in ("timestamp", "index", "task_index")]
    return {k: np.stack([np.asarray(v) for v in ds.hf_dataset.with_format("numpy")[k]]) for k in keys}


def _assert_same(a: Path, b: Path) -> None:
    fa, fb = _frames(a), _frames(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)


@pytest.fixture(scope="module")
def weak(tmp_path_factory):
    from act_fixtures import save_untrained_act

    # stats of a straight push: the untrained model drives roughly +x, unaimed, so the oracle has failures to catch
    stats = {
        f"observation.images.{c}": {"mean": np.full((3, 1, 1), 0.3), "std": np.full((3, 1, 1), 0.2)}
        for c in ("left", "right")
    }
    stats |= {
        F.STATE: {"mean": np.array([-40.0, 0, 0]), "std": np.array([5.0, 3, 3])},
        F.ACTION: {"mean": np.array([10.0, 0, 0]), "std": np.array([0.5, 0.5, 0.5])},
    }
    return save_untrained_act(tmp_path_factory.mktemp("weak") / "act", 64, ("left", "right"), stats=stats)


def test_manual_on_the_sim_robot_is_the_env_recording(tmp_path):
    env = record_main(
        [
            "--mode=manual",
            "--oracle_human_like=false",
            "--env.reference_images=true",
            "--env.image_size=64",
            f"--dataset.root={tmp_path / 'env'}",
            *COMMON,
        ]
    )
    rob = record_main(
        [
            "--mode=manual",
            "--robot.type=lhi_sim_wire",
            "--teleop.type=lhi_sim_oracle",
            "--teleop.watch=false",
            "--robot.env.image_size=64",
            f"--dataset.root={tmp_path / 'robot'}",
            f"--summary_path={tmp_path / 'summary.json'}",
            *COMMON,
        ]
    )
    assert json.loads((tmp_path / "summary.json").read_text())["frames"] == rob.frames
    assert rob.episodes == env.episodes == 2 and rob.frames == env.frames and rob.successes == env.successes
    assert env.noise_events > 0 and rob.noise_events == env.noise_events  # Algorithm 1's noise, same draws
    _assert_same(tmp_path / "env", tmp_path / "robot")
    f = _frames(tmp_path / "robot")
    assert not np.allclose(f[F.ACTION], f[F.EXECUTED_ACTION])  # ṽ = M v executed, clean v stored
    assert set(F.dataset_features()) <= set(f) | {
        "observation.images." + c for c in F.CAMERAS + F.REF_CAMERAS
    }


def test_lhi_on_the_sim_robot_is_the_env_recording(tmp_path, weak):
    """Algorithm 2: the weak ACT drives, the oracle's button (TeleopEvents.IS_INTERVENTION) takes over."""
    common = ["--mode=lhi", f"--policy.path={weak}", *COMMON]
    env = record_main(
        [
            *common,
            "--lhi_trigger=imminent",
            "--env.reference_images=false",
            "--env.image_size=64",
            "--env.max_episode_steps=40",
            f"--dataset.root={tmp_path / 'env'}",
        ]
    )
    rob = record_main(
        [
            *common,
            "--robot.type=lhi_sim_wire",
            "--robot.env.reference_images=false",
            "--robot.env.image_size=64",
            "--robot.env.episode_length=40",
            "--teleop.type=lhi_sim_oracle",
            f"--dataset.root={tmp_path / 'robot'}",
        ]
    )
    assert rob.interventions == env.interventions > 0 and rob.intervention_frames == env.intervention_frames
    _assert_same(tmp_path / "env", tmp_path / "robot")
    f = _frames(tmp_path / "robot")
    c = f[F.INTERVENTION_LABEL].reshape(-1) > 0.5
    # the operator drives while pressed
    np.testing.assert_array_equal(f[F.EXECUTED_ACTION][c], f[F.ACTION][c])
    np.testing.assert_array_equal(f[F.EXECUTED_ACTION][~c], f[F.POLICY_ACTION][~c])
    assert f[F.RECOVERY_STEPS].max() >= 1


def test_robot_path_errors_before_writing(tmp_path, weak, capsys):
    from lerobot_lhi import cli

    root = tmp_path / "x"

    def refused(args, message):
        with pytest.raises(SystemExit) as e:
            cli.main(["record", *args])
        assert e.value.code == 2 and message in capsys.readouterr().err

    refused(["--robot.type=lhi_sim_wire", f"--dataset.root={root}"], "teleoperator")
    refused(
        ["--mode=lhi", "--robot.type=lhi_sim_wire", "--teleop.type=lhi_sim_oracle", f"--dataset.root={root}"],
        "weak model",
    )
    refused(
        [
            "--mode=lhi",
            f"--policy.path={weak}",
            "--robot.type=lhi_sim_wire",
            "--robot.env.reference_images=false",
            "--robot.env.image_size=64",
            "--teleop.type=lhi_sim_oracle",
            "--robot_loop.intervention_key=button",
            "--episodes=1",
            f"--dataset.root={root}",
        ],
        "intervention_key",
    )
    assert not root.exists()


def test_sim_robot_under_lerobot_factories():
    from lerobot.robots import make_robot_from_config
    from lerobot.teleoperators import make_teleoperator_from_config
    from lerobot.teleoperators.utils import TeleopEvents

    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig
    from lerobot_lhi.robots.config_sim_wire import LHISimWireConfig
    from lerobot_lhi.robots.teleoperators.config_sim_oracle import LHISimOracleConfig

    scene = WireInsertionEnvConfig(image_size=64, reference_images=False)
    robot = make_robot_from_config(LHISimWireConfig(id="factories", env=scene, seed=3))
    with pytest.raises(RuntimeError, match="not connected"):
        robot.get_observation()
    robot.connect()
    teleop = make_teleoperator_from_config(LHISimOracleConfig(robot_id="factories", watch=False))
    teleop.connect()
    try:
        obs = robot.get_observation()
        assert set(obs) == {"x.pos", "y.pos", "z.pos", "left", "right"} and obs["left"].shape == (64, 64, 3)
        seeds = []
        for _ in range(400):  # the exact oracle inserts; auto_reset starts the next episode (seed + 1)
            sent = robot.send_action(teleop.get_action())
            assert teleop.get_teleop_events()[TeleopEvents.IS_INTERVENTION] is False
            if robot.last_outcome and robot.last_outcome["seed"] not in seeds:
                seeds.append(robot.last_outcome["seed"])
                assert robot.last_outcome["success"]
            if len(seeds) == 2:
                break
        assert seeds == [3, 4] and robot.seed == 5
        assert max(abs(v) for v in sent.values()) <= 20.0
        x0 = robot.get_observation()["x.pos"]
        # a position target
        robot.send_action({"x.pos": x0 + 0.5, "y.pos": obs["y.pos"], "z.pos": obs["z.pos"]})
        assert robot.get_observation()["x.pos"] == pytest.approx(x0 + 0.5, abs=0.1)
        with pytest.raises(ValueError, match="x.vel"):
            robot.send_action({"joint_1.pos": 0.0})
        with pytest.raises(ValueError, match="finite"):
            robot.send_action({"x.vel": float("nan"), "y.vel": 0.0, "z.vel": 0.0})
    finally:
        teleop.disconnect()
        robot.disconnect()
    assert not robot.is_connected


@pytest.mark.slow
def test_record_train_then_lerobot_rollout_with_our_policy(tmp_path):
    """The whole robot path without hardware: record on the sim robot, train stage 1, deploy with lerobot-rollout."""
    data = tmp_path / "manual"
    record_main(
        [
            "--mode=manual",
            "--robot.type=lhi_sim_wire",
            "--robot.env.reference_images=false",
            "--robot.env.image_size=64",
            "--teleop.type=lhi_sim_oracle",
            "--teleop.watch=false",
            "--episodes=3",
            "--progress=false",
            f"--dataset.root={data}",
        ]
    )
    env = dict(os.environ, HF_LEROBOT_HOME=str(tmp_path / "hfl"), HF_HUB_OFFLINE="1", WANDB_MODE="disabled")
    r = subprocess.run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=lhi",
            "--policy.stage=insertion",
            "--policy.extractor=cnn2",
            "--policy.use_reference_images=false",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--num_workers=0",
            "--dataset.video_backend=pyav",
            "--dataset.repo_id=local/manual",
            f"--dataset.root={data}",
            "--steps=3",
            "--batch_size=4",
            f"--output_dir={tmp_path / 's1'}",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    r = subprocess.run(
        [
            str(BIN / "lerobot-rollout"),
            "--strategy.type=base",
            "--robot.type=lhi_sim_wire",
            "--robot.env.reference_images=false",
            "--robot.env.image_size=64",
            f"--policy.path={tmp_path / 's1/checkpoints/last/pretrained_model'}",
            "--fps=20",
            "--duration=3",
            "--device=cpu",
            "--play_sounds=false",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=600,
    )
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-3000:]
    assert "Robot connected: lhi_sim_wire" in log and "Rollout finished" in log


def _lerobot(command: str, *flags, tmp_path) -> str:
    env = dict(os.environ, HF_LEROBOT_HOME=str(tmp_path / "hfl"), HF_HUB_OFFLINE="1")
    r = subprocess.run(
        [str(BIN / command), *flags], capture_output=True, text=True, cwd=REPO, env=env, timeout=600
    )
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-3000:]  # (LeRobot logs torchcodec's load failure as a traceback: not ours)
    return log


def test_lerobots_own_record_teleoperate_and_replay_on_the_sim_robot(tmp_path):
    """`lerobot-record`, `lerobot-teleoperate`, `lerobot-replay` (the installed commands) with our robot and
    teleoperator types: LeRobot reads ``robot.cameras`` and connects the teleoperator before the robot."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    robot = ["--robot.type=lhi_sim_wire", "--robot.env.image_size=32", "--robot.env.reference_images=false"]
    teleop = ["--teleop.type=lhi_sim_oracle", "--teleop.watch=false"]
    root = tmp_path / "rec"
    _lerobot(
        "lerobot-record",
        *robot,
        "--robot.env.episode_length=10",
        *teleop,
        "--dataset.repo_id=local/x",
        f"--dataset.root={root}",
        "--dataset.num_episodes=2",
        "--dataset.single_task=insert the wire",
        "--dataset.episode_time_s=1",
        "--dataset.reset_time_s=0",
        "--dataset.fps=20",
        "--dataset.video=false",
        "--dataset.push_to_hub=false",
        "--display_data=false",
        "--play_sounds=false",
        tmp_path=tmp_path,
    )
    ds = LeRobotDataset("local/x", root=root)
    assert ds.meta.total_episodes == 2 and len(ds) > 0
    assert {"observation.images.left", "observation.images.right", "action"} <= set(ds.meta.features)
    assert np.abs(np.asarray(ds.hf_dataset.with_format("numpy")["action"])).max() > 0  # the oracle drove
    log = _lerobot(
        "lerobot-teleoperate",
        *robot,
        *teleop,
        "--fps=20",
        "--teleop_time_s=1",
        "--display_data=false",
        tmp_path=tmp_path,
    )
    assert "lhi_sim_wire robots are connected" not in log
    _lerobot(
        "lerobot-replay",
        *robot,
        "--dataset.repo_id=local/x",
        f"--dataset.root={root}",
        "--dataset.episode=0",
        "--dataset.fps=20",
        "--play_sounds=false",
        tmp_path=tmp_path,
    )


def test_sigterm_stops_the_robot_path_like_the_env_path(tmp_path):
    """One session for both paths: a kill ends a robot recording as Ctrl-C does (exit 143, the finished episodes
    finalised, the one in progress dropped), and a run that saved nothing leaves no folder behind."""
    import signal
    import time

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "ds"
    cmd = [
        sys.executable,
        "-m",
        "lerobot_lhi.cli",
        "record",
        "--mode=manual",
        "--robot.type=lhi_sim_wire",
        "--robot.env.image_size=32",
        "--robot.env.reference_images=false",
        "--teleop.type=lhi_sim_oracle",
        "--teleop.watch=false",
        "--episodes=200",
        "--progress=false",
        "--dataset.storage=image",
        f"--dataset.root={root}",
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=dict(os.environ, HF_HUB_OFFLINE="1"),
    )
    deadline = time.time() + 120
    info = root / "meta" / "info.json"
    while time.time() < deadline and not (info.exists() and '"total_episodes": 1' in info.read_text()):
        assert proc.poll() is None, "recorder exited early"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "[interrupted]" in out, out
    ds = LeRobotDataset("local/x", root=root)
    assert ds.meta.total_episodes >= 1 and len(ds) == ds.meta.total_frames
    assert not (root / "images").exists()


_RECORD_SIM = [
    "--robot.type=lhi_sim_wire",
    "--robot.env.image_size=32",
    "--robot.env.reference_images=false",
    "--teleop.type=lhi_sim_oracle",
    "--teleop.watch=false",
    "--dataset.repo_id=local/x",
    "--dataset.single_task=insert the wire",
    "--dataset.video=false",
    "--dataset.push_to_hub=false",
    "--display_data=false",
    "--play_sounds=false",
]


def test_lerobot_record_refuses_a_dataset_fps_the_sim_does_not_run_at(tmp_path):
    """LeRobot's default --dataset.fps is 30; the scene steps at 20 Hz. Refused with one line when the robot is
    made, before the dataset is created (exit 2, as a usage error: an exception there would be wrapped by LeRobot
    in a ValueError printing the robot's whole config first)."""
    root = tmp_path / "rec"
    env = dict(os.environ, HF_LEROBOT_HOME=str(tmp_path / "hfl"), HF_HUB_OFFLINE="1")
    r = subprocess.run(
        [str(BIN / "lerobot-record"), *_RECORD_SIM, f"--dataset.root={root}", "--dataset.num_episodes=1"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=600,
    )
    lines = [line for line in r.stderr.splitlines() if "error" in line.lower()]
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("lerobot-record: error: --dataset.fps: got 30"), lines
    assert "--dataset.fps=20" in lines[0] and not root.exists()


def test_one_sim_episode_is_one_lerobot_episode(tmp_path):
    """LeRobot's episode (3 s = 60 frames at 20 Hz) is longer than the sim's (10 steps): each dataset episode
    holds one sim episode, a fresh one per dataset episode (seeds 0, 1), and the 3 s reset period is skipped; so
    lerobot-replay of an episode ends where its sim episode ended."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_lhi.robots.config_sim_wire import LHISimWireConfig
    from lerobot_lhi.robots.sim_wire import LHISimWire

    root = tmp_path / "rec"
    _lerobot(
        "lerobot-record",
        *_RECORD_SIM,
        "--robot.env.episode_length=10",
        f"--dataset.root={root}",
        "--dataset.num_episodes=2",
        "--dataset.episode_time_s=3",
        "--dataset.reset_time_s=3",
        "--dataset.fps=20",
        tmp_path=tmp_path,
    )
    ds = LeRobotDataset("local/x", root=root)
    lengths = [int(e["length"]) for e in ds.meta.episodes]
    assert ds.meta.total_episodes == 2 and all(1 <= n <= 10 for n in lengths), lengths
    # each episode starts on its own seed's scene: the first state is the reset state of seed 0, then seed 1
    cfg = LHISimWireConfig(seed=0)
    cfg.env.image_size, cfg.env.reference_images, cfg.env.episode_length = 32, False, 10
    sim = LHISimWire(cfg)
    sim.connect()
    try:
        starts = []
        for seed in (0, 1):
            sim.new_episode(seed)
            starts.append([sim.get_observation()[k] for k in ("x.pos", "y.pos", "z.pos")])
    finally:
        sim.disconnect()
    states = np.asarray(ds.hf_dataset.with_format("numpy")["observation.state"])
    first = np.cumsum([0, *lengths[:-1]])
    np.testing.assert_allclose(states[first], starts, atol=1e-4)
