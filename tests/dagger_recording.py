"""Record a dataset with LeRobot's own DAgger strategy (``lerobot-rollout --strategy.type=dagger``) on the sim robot.

Everything is LeRobot's code path: ``RolloutConfig`` -> ``build_rollout_context`` -> ``create_strategy`` ->
``DAggerStrategy.setup / run / teardown`` (what ``lerobot.scripts.lerobot_rollout.rollout`` does). The only stand-in
is the operator's keyboard: the rollout's key listener is unavailable without a TTY, so a thread presses the same
transitions (pause_resume = space, correction = tab) on a time schedule; the scripted oracle teleoperator drives
the corrections.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

# (seconds after the start, DAgger event): two corrections, so labels have two intervention segments
SCHEDULE = (
    (0.8, "pause_resume"),
    (0.9, "correction"),
    (1.6, "correction"),
    (1.7, "pause_resume"),
    (2.6, "pause_resume"),
    (2.7, "correction"),
    (3.2, "correction"),
    (3.3, "pause_resume"),
)


def record_dagger(
    root: Path,
    policy_path: Path,
    *,
    record_autonomous: bool = True,
    duration_s: float = 4.0,
    episode_s: float | None = 2.0,
    image_size: int = 64,
    schedule=SCHEDULE,
    num_episodes: int = 2,
    fps: int = 20,
) -> str:
    """Run LeRobot's DAgger rollout; returns the dataset's (time-stamped) repo id. ``episode_s``: rotate the
    continuous recording every so many seconds (LeRobot derives it from a video-size target, minutes here)."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.configs.dataset import DatasetRecordConfig
    from lerobot.rollout import RolloutConfig, build_rollout_context, create_strategy
    from lerobot.rollout.configs import DAggerStrategyConfig

    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig
    from lerobot_lhi.robots.config_sim_wire import LHISimWireConfig
    from lerobot_lhi.robots.teleoperators.config_sim_oracle import LHISimOracleConfig

    policy = PreTrainedConfig.from_pretrained(policy_path)
    policy.pretrained_path = policy_path
    cfg = RolloutConfig(
        robot=LHISimWireConfig(
            id="dagger_test", env=WireInsertionEnvConfig(image_size=image_size, reference_images=False)
        ),
        teleop=LHISimOracleConfig(watch=False),
        policy=policy,
        strategy=DAggerStrategyConfig(
            num_episodes=num_episodes, record_autonomous=record_autonomous, smooth_handover=False
        ),
        dataset=DatasetRecordConfig(
            repo_id="local/rollout_dagger",
            single_task="insert the wire",
            root=str(root),
            fps=fps,
            push_to_hub=False,
            streaming_encoding=True,
            encoder_threads=1,
        ),
        fps=fps,
        duration=duration_s,
        device="cpu",
        play_sounds=False,
        return_to_initial_position=False,
    )
    stop = threading.Event()
    ctx = build_rollout_context(cfg, stop)
    strategy = create_strategy(cfg.strategy)
    strategy.setup(ctx)
    if episode_s is not None:
        strategy._episode_duration_s = episode_s

    def operator():
        t0 = time.perf_counter()
        for at, event in schedule:
            time.sleep(max(0.0, t0 + at - time.perf_counter()))
            strategy._events.request_transition(event)

    presser = threading.Thread(target=operator, daemon=True)
    presser.start()
    try:
        strategy.run(ctx)
    finally:
        strategy.teardown(ctx)
        presser.join(timeout=5)
    return ctx.data.dataset.repo_id


def record_dagger_cli(
    root: Path, policy_path: Path, log_path: Path, *, duration_s: float = 8.0, timeout_s: float = 300.0
) -> str:
    """The same through the ``lerobot-rollout`` command itself: the operator's keys (space, tab) go to its
    terminal key listener through a pseudo-terminal. Returns the log."""
    import os
    import pty
    import subprocess
    import sys

    cmd = [
        str(Path(sys.executable).parent / "lerobot-rollout"),
        "--strategy.type=dagger",
        "--strategy.record_autonomous=true",
        "--strategy.num_episodes=1",
        "--strategy.smooth_handover=false",
        "--robot.type=lhi_sim_wire",
        "--robot.env.reference_images=false",
        "--robot.env.image_size=64",
        "--teleop.type=lhi_sim_oracle",
        "--teleop.watch=false",
        f"--policy.path={policy_path}",
        "--dataset.repo_id=local/rollout_cli",
        f"--dataset.root={root}",
        "--dataset.single_task=insert the wire",
        "--dataset.push_to_hub=false",
        "--dataset.streaming_encoding=true",
        "--fps=20",
        f"--duration={duration_s}",
        "--device=cpu",
        "--play_sounds=false",
        "--return_to_initial_position=false",
    ]
    master, slave = pty.openpty()
    # the terminal backend
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdin=slave, stdout=log, stderr=subprocess.STDOUT, env=env)
    os.close(slave)
    try:
        deadline = time.monotonic() + timeout_s
        while "recording started" not in log_path.read_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(
                    "lerobot-rollout did not start recording:\n" + log_path.read_text()[-3000:]
                )
            time.sleep(0.1)
        # pause, correct, stop, resume
        for key, wait in ((b" ", 1.0), (b"\t", 0.1), (b"\t", 1.0), (b" ", 0.1)):
            time.sleep(wait)
            os.write(master, key)
        proc.wait(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    out = log_path.read_text()
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-rollout exited {proc.returncode}:\n{out[-3000:]}")
    return out
