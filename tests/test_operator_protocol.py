"""The Operator protocol (reset / act / close): every operator the project ships is one, the recorder closes its
operator however the recording ends (both paths: the env, a LeRobot robot), and the robot path's operator converts a
teleoperator's delta as the env path's does, from one read per tick."""

import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_lhi.operators.base import Operator
from lerobot_lhi.operators.oracle import OracleOperator
from lerobot_lhi.operators.teleop import TeleopCommand, TeleopOperator

sys.path.insert(0, str(Path(__file__).parent))
from test_teleop_adapter import ScriptedTeleop, ScriptedTeleopConfig  # noqa: E402

STEPS = 20  # per episode; the recordings below have 2


def _teleop(tmp_path, **kw):
    return ScriptedTeleop(ScriptedTeleopConfig(calibration_dir=tmp_path / "calib", **kw))


def test_every_shipped_operator_is_an_operator(tmp_path):
    from lerobot_lhi.experiments import render
    from lerobot_lhi.operators.watch import LHI_TRIGGERS, WatchOracle
    from lerobot_lhi.recording.record import RecordConfig
    from lerobot_lhi.recording.sources import make_operator

    ops = [
        OracleOperator(),
        OracleOperator(watch=True, human_like=True),
        *(WatchOracle(t) for t in LHI_TRIGGERS),
        *(render.make_operator(name) for name in render.OPERATORS),
        make_operator(RecordConfig(mode="manual")),
        make_operator(RecordConfig(mode="lhi")),
        TeleopOperator(_teleop(tmp_path)),
        TeleopCommand(_teleop(tmp_path)),
    ]
    for op in ops:
        assert isinstance(op, Operator), type(op).__name__
        assert op.episode_info() == {} or type(op) is WatchOracle
    mixed = WatchOracle("mixed")
    triggers = set()
    for seed in range(8):
        mixed.reset(seed)
        triggers.add(mixed.episode_info()["trigger"])
    assert triggers == {"failure", "imminent"}

    class ActOnly:  # reset and act, no close: not an operator
        def reset(self, seed=None): ...

        def act(self, observation, state=None): ...

    assert not isinstance(ActOnly(), Operator)
    with pytest.raises(TypeError, match="privileged state"):
        OracleOperator().act(None)


def _ending(ending: str):
    if ending == "error":
        raise RuntimeError("the operator failed")
    if ending == "ctrl-c":
        raise KeyboardInterrupt
    os.kill(os.getpid(), signal.SIGTERM)  # the recorder's handler raises KeyboardInterrupt here


@pytest.mark.parametrize("ending", ["end", "error", "ctrl-c", "sigterm"])
@pytest.mark.parametrize("path", ["oracle", "human", "robot"])
def test_the_recorder_closes_its_operator_however_it_ends(tmp_path, monkeypatch, path, ending):
    """A real operator records 2 episodes; it ends normally, fails, or gets Ctrl-C / SIGTERM in episode 2: close()
    runs exactly once every time, and a teleoperator the operator connected is disconnected."""
    import lerobot.teleoperators as lt

    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig
    from lerobot_lhi.operators import teleop as T
    from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
    from lerobot_lhi.robots.config_sim_wire import LHISimWireConfig

    cls = {"oracle": OracleOperator, "human": TeleopOperator, "robot": TeleopCommand}[path]
    calls = {"act": 0, "close": 0}
    act, close = cls.act, cls.close

    def spy_act(self, *args, **kwargs):
        calls["act"] += 1
        if ending != "end" and calls["act"] == STEPS + 5:
            _ending(ending)
        return act(self, *args, **kwargs)

    def spy_close(self):
        calls["close"] += 1
        close(self)

    monkeypatch.setattr(cls, "act", spy_act)
    monkeypatch.setattr(cls, "close", spy_close)
    teleops = []
    monkeypatch.setattr(T, "has_display", lambda: True)
    monkeypatch.setattr(
        lt, "make_teleoperator_from_config", lambda c: teleops.append(ScriptedTeleop(c)) or teleops[-1]
    )
    root, sigterm = tmp_path / "ds", signal.getsignal(signal.SIGTERM)
    cfg = RecordConfig(
        mode="manual",
        operator="oracle" if path == "oracle" else "human",
        preview=False,
        realtime=False,
        episodes=2,
        progress=False,
        teleop=None if path == "oracle" else ScriptedTeleopConfig(calibration_dir=tmp_path / "calib"),
        env=EnvOptions(image_size=32, reference_images=False, max_episode_steps=STEPS),
        robot=None
        if path != "robot"
        else LHISimWireConfig(
            env=WireInsertionEnvConfig(image_size=32, reference_images=False, episode_length=STEPS)
        ),
        dataset=DatasetOptions(repo_id="local/x", root=str(root), storage="image"),
    )
    if ending == "error":
        with pytest.raises(RuntimeError, match="the operator failed"):
            record(cfg)
    else:
        s = record(cfg)
        assert s.dataset_episodes == (2 if ending == "end" else 1) and s.interrupted == (ending != "end")
    assert calls["close"] == 1 and calls["act"] == (2 * STEPS if ending == "end" else STEPS + 5)
    if path != "oracle":
        (teleop,) = teleops
        assert teleop.t > 0 and not teleop.is_connected
    assert signal.getsignal(signal.SIGTERM) is sigterm  # the recorder put the handler back


def test_the_robot_operator_converts_a_delta_as_the_env_operator_does(tmp_path):
    """The robot path's TeleopCommand reads the teleoperator once per tick and converts the delta with
    TeleopOperator.command (axes, scaling, button); a teleoperator that is no Cartesian one is named."""
    a, b = (_teleop(tmp_path, press_from=2, press_to=4) for _ in range(2))
    env_op, robot_op = (
        TeleopOperator(a, speed_mm_s=8.0, axes="-y,x,z"),
        TeleopCommand(b, speed_mm_s=8.0, axes="-y,x,z"),
    )
    pressed = []
    for op in (env_op, robot_op):
        op.connect()
        op.reset(0)
    for _ in range(5):
        x, y = env_op.act({"pixels": {}}), robot_op.act({"pixels": {}})
        np.testing.assert_array_equal(x.velocity, y.velocity)
        assert x.intervention == y.intervention == robot_op.event("IS_INTERVENTION")
        pressed.append(y.intervention)
    np.testing.assert_allclose(y.velocity, [0.8, 8.0, 0.0], atol=1e-6)
    assert pressed == [False, False, True, True, False] and a.t == b.t == 5
    robot_op.close()
    assert not b.is_connected

    class Joints:
        def get_action(self):
            return {"shoulder.pos": 0.0}

    with pytest.raises(ValueError, match=r"teleoperator Joints gives \['shoulder.pos'\]; a Cartesian delta"):
        TeleopCommand(Joints()).act({})


def test_a_teleoperator_is_never_left_connected_when_set_up_fails(tmp_path, monkeypatch):
    """The env fails to build: the person's teleoperator is not connected (it used to be connected first, and
    nothing disconnected it)."""
    import lerobot.teleoperators as lt

    from lerobot_lhi.operators import teleop as T
    from lerobot_lhi.recording import record as R, sources

    teleops = []
    monkeypatch.setattr(T, "has_display", lambda: True)
    monkeypatch.setattr(
        lt, "make_teleoperator_from_config", lambda c: teleops.append(ScriptedTeleop(c)) or teleops[-1]
    )

    def broken_env(cfg):
        raise RuntimeError("the env failed")

    monkeypatch.setattr(sources, "make_env", broken_env)
    cfg = R.RecordConfig(
        mode="manual",
        operator="human",
        preview=False,
        realtime=False,
        episodes=1,
        progress=False,
        teleop=ScriptedTeleopConfig(calibration_dir=tmp_path / "calib"),
        env=R.EnvOptions(image_size=32, reference_images=False, max_episode_steps=STEPS),
        dataset=R.DatasetOptions(repo_id="local/x", root=str(tmp_path / "ds"), storage="image"),
    )
    with pytest.raises(RuntimeError, match="the env failed"):
        R.record(cfg)
    assert all(not t.is_connected for t in teleops)
    assert not (tmp_path / "ds").exists()
