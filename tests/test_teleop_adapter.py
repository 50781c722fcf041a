"""The LeRobot-teleoperator adapter, driven by a scripted fake teleoperator (a real Teleoperator subclass)."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.teleoperators.teleoperator import Teleoperator
from lerobot.teleoperators.utils import TeleopEvents

from lerobot_lhi.operators import teleop as T
from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, PolicyOptions, RecordConfig, record
from lerobot_lhi.recording.root import RecordingError


@TeleoperatorConfig.register_subclass("lhi_test_scripted")
@dataclass(kw_only=True)
class ScriptedTeleopConfig(TeleoperatorConfig):
    press_from: int = 10_000  # step at which the intervention button goes down
    press_to: int = 10_000


class ScriptedTeleop(Teleoperator):
    """Pushes +x (delta_x = 1) with a small -y correction; holds IS_INTERVENTION on steps [press_from, press_to)."""

    config_class = ScriptedTeleopConfig
    name = "lhi_test_scripted"

    def __init__(self, config):
        super().__init__(config)
        self.config, self.t, self._connected = config, 0, False

    action_features = property(lambda self: {"delta_x": float, "delta_y": float, "delta_z": float})
    feedback_features = property(lambda self: {})
    is_connected = property(lambda self: self._connected)
    is_calibrated = property(lambda self: True)

    def connect(self, calibrate=True):
        self._connected = True

    def calibrate(self):
        pass

    def configure(self):
        pass

    def get_action(self):
        self.t += 1
        pressed = self.config.press_from <= self.t - 1 < self.config.press_to
        return {"delta_x": -1.0 if pressed else 1.0, "delta_y": -0.1, "delta_z": 0.0}

    def get_teleop_events(self):
        return {
            TeleopEvents.IS_INTERVENTION: self.config.press_from <= self.t - 1 < self.config.press_to,
            TeleopEvents.TERMINATE_EPISODE: False,
        }

    def send_feedback(self, feedback):
        pass

    def disconnect(self):
        self._connected = False


def recorded_frames(root) -> pd.DataFrame:
    """Every frame a recording wrote under ``root``, from its parquet files."""
    import pyarrow.parquet as pq

    return pd.concat([pq.read_table(f).to_pandas() for f in sorted(Path(root, "data").glob("*/*.parquet"))])


def record_scripted(tmp_path, root, repo_id, image_size, max_steps, teleop=None, **cfg):
    """record() with a person's operator at the scripted teleoperator into ``root`` (image storage)."""
    return record(
        RecordConfig(
            operator="human",
            progress=False,
            teleop=teleop or ScriptedTeleopConfig(calibration_dir=tmp_path / "c"),
            env=EnvOptions(image_size=image_size, max_episode_steps=max_steps),
            dataset=DatasetOptions(repo_id=repo_id, root=str(root), storage="image"),
            **cfg,
        )
    )


def _teleop(tmp_path, **kw):
    return ScriptedTeleop(ScriptedTeleopConfig(calibration_dir=tmp_path / "calib", **kw))


def test_adapter_maps_delta_and_button(tmp_path):
    op = T.TeleopOperator(_teleop(tmp_path, press_from=1, press_to=2), speed_mm_s=8.0)
    op.connect()
    obs = {"pixels": {}}
    a = op.act(obs, None)
    np.testing.assert_allclose(a.velocity, [8.0, -0.8, 0.0], atol=1e-6)
    assert a.velocity.dtype == np.float32 and not a.intervention
    b = op.act(obs, None)
    assert b.intervention and b.velocity[0] < 0
    assert not op.act(obs, None).intervention
    op.close()


def test_adapter_rejects_non_cartesian_teleop():
    class Joints:
        def get_action(self):
            return {"shoulder.pos": 0.0}

    with pytest.raises(ValueError, match="Cartesian delta"):
        T.TeleopOperator(Joints()).act({"pixels": {}}, None)


def test_stereo_preview_compose():
    px = {
        k: np.full((8, 8, 3), i, np.uint8) for i, k in enumerate(["left", "right", "left_ref", "right_ref"])
    }
    pair = np.concatenate([px["left"], px["right"]], axis=1)
    refs = np.concatenate([px["left_ref"], px["right_ref"]], axis=1)
    img = T.StereoPreview.compose(pair, refs, scale=2)
    assert img.shape == (32, 32, 3)
    assert img[0, 0, 0] == 0 and img[0, -1, 0] == 1 and img[-1, 0, 0] == 2  # left | right over the refs
    cue = T.Cue(0.5, np.array([-10.0, 0, 0]), lhi=True, pressed=True, press_steps=3)
    assert "recovery step 3" in cue.text()
    banner = T.StereoPreview.compose(pair, None, scale=2, cue=cue)
    assert banner.shape == (T.StereoPreview.BANNER_PX + 16, 32, 3)
    assert tuple(banner[10, 8]) == (200, 30, 30)  # red while the button is held
    released = T.StereoPreview.compose(
        pair, None, scale=2, cue=T.Cue(0.5, np.zeros(3), lhi=True, presses=1, recovery_frames=3)
    )
    assert tuple(released[10, 8]) == (40, 40, 40)


@pytest.mark.parametrize(
    "teleop_type, package, extra", [("keyboard_ee", "pynput", "keyboard"), ("gamepad", "pygame", "gamepad")]
)
def test_missing_teleop_package_is_one_line_naming_the_extra(
    tmp_path, monkeypatch, capsys, teleop_type, package, extra
):
    """A fresh install without the teleoperator's package: LeRobot's own check fails, we print one line."""
    from lerobot.utils import import_utils

    from lerobot_lhi import cli

    monkeypatch.setitem(import_utils._require_package_cache, package, False)  # as if not installed
    monkeypatch.setattr(T, "has_display", lambda: True)
    root = tmp_path / "never"
    with pytest.raises(SystemExit) as e:
        cli.main(
            [
                "record",
                "--mode=manual",
                "--operator=human",
                f"--teleop.type={teleop_type}",
                f"--dataset.root={root}",
                "--progress=false",
            ]
        )
    assert e.value.code == 2
    msg = capsys.readouterr().err.strip()
    assert msg.startswith(f"lerobot-lhi record: error: --teleop.type={teleop_type} needs {package}")
    assert f"pip install 'lerobot_policy_lhi[{extra}]'" in msg and "\n" not in msg
    assert not root.exists()


def test_human_mode_without_display_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(T.sys, "platform", "linux")
    root = tmp_path / "never"
    cfg = RecordConfig(
        mode="manual",
        operator="human",
        episodes=1,
        progress=False,
        teleop=ScriptedTeleopConfig(calibration_dir=tmp_path / "c"),
        dataset=DatasetOptions(repo_id="local/x", root=str(root)),
    )
    with pytest.raises(T.NoDisplayError, match="needs a display.*--operator=oracle"):
        record(cfg)
    assert not root.exists()
    with pytest.raises(T.NoDisplayError):
        T.StereoPreview()
    monkeypatch.setenv("DISPLAY", ":99")
    with pytest.raises(RecordingError, match="--teleop.type"):
        record(
            RecordConfig(
                mode="manual",
                operator="human",
                episodes=1,
                progress=False,
                dataset=DatasetOptions(repo_id="local/x", root=str(root)),
            )
        )
    assert not root.exists()


def test_record_manual_and_lhi_with_scripted_teleop(tmp_path, monkeypatch):
    """Both modes through record() with a person's teleoperator (display faked, preview off)."""
    import lerobot.teleoperators as lt

    monkeypatch.setattr(T, "has_display", lambda: True)
    monkeypatch.setattr(lt, "make_teleoperator_from_config", lambda c: ScriptedTeleop(c))
    root = tmp_path / "manual"
    s = record_scripted(
        tmp_path, root, "local/t", 32, 60, mode="manual", preview=False, realtime=False, episodes=1
    )
    assert s.dataset_episodes == 1
    df = recorded_frames(root)
    act = np.stack(df[F.ACTION].to_numpy())
    np.testing.assert_allclose(act[0], [10.0, -1.0, 0.0], atol=1e-5)  # teleop_speed 10 mm/s x delta
    # LHI: the teleop's button decides c_t; the weak policy drives otherwise
    from act_fixtures import save_untrained_act
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    act_dir = save_untrained_act(
        tmp_path / "act", 32, stats=LeRobotDatasetMetadata("local/t", root=root).stats
    )
    root2 = tmp_path / "lhi"
    s2 = record_scripted(
        tmp_path,
        root2,
        "local/t2",
        32,
        40,
        teleop=ScriptedTeleopConfig(calibration_dir=tmp_path / "c", press_from=5, press_to=12),
        mode="lhi",
        preview=False,
        realtime=False,
        episodes=1,
        policy=PolicyOptions(path=str(act_dir)),
    )
    df2 = recorded_frames(root2)
    c = df2[F.INTERVENTION].to_numpy()
    assert c[5:12].all() and not c[:5].any() and s2.interventions == 1
    np.testing.assert_array_equal(df2[F.RECOVERY_STEPS].to_numpy()[4:13], [0, 7, 6, 5, 4, 3, 2, 1, 0])


def test_realtime_pacing(tmp_path):
    import time

    op = T.TeleopOperator(_teleop(tmp_path), realtime_hz=50.0)
    op.connect()
    t0 = time.monotonic()
    for _ in range(6):
        op.act({"pixels": {}}, None)
    assert time.monotonic() - t0 >= 5 / 50.0 * 0.9  # 6 ticks at 50 Hz: at least 5 periods


def test_control_clock_names_its_late_ticks_per_episode():
    import time

    clock = T.ControlClock(20.0)  # 50 ms a tick, late from 5 ms past its deadline
    for _ in range(2):  # two episodes: tick 1 of each starts 30 ms late
        clock.restart()
        clock.wait()
        time.sleep(0.08)
        assert clock.wait()
    report = clock.report()
    assert report["frames"] == 4 and report["late_frames"] == 2
    assert report["late_ticks"] == [1, 1] and report["worst_late_ms"] >= 25


def test_paced_loop_writes_its_frames_after_its_last_tick_and_the_same_frames(tmp_path, monkeypatch):
    """A person's loop at wall-clock speed hands its episode to the writer once the episode ends (no encoding or
    PNG beside the 20 Hz ticks), and the dataset holds exactly what an unpaced run of the same commands writes."""
    import time

    import lerobot.teleoperators as lt

    from lerobot_lhi.recording.writer import DatasetRecorder

    monkeypatch.setattr(T, "has_display", lambda: True)
    monkeypatch.setattr(lt, "make_teleoperator_from_config", lambda c: ScriptedTeleop(c))
    times = {"tick": [], "frame": []}
    wait, add_frame = T.ControlClock.wait, DatasetRecorder.add_frame
    monkeypatch.setattr(T.ControlClock, "wait", lambda c: times["tick"].append(time.monotonic()) or wait(c))
    monkeypatch.setattr(
        DatasetRecorder, "add_frame", lambda r, f: times["frame"].append(time.monotonic()) or add_frame(r, f)
    )
    frames = {}
    for realtime in (True, False):
        root = tmp_path / f"realtime_{realtime}"
        times["tick"].clear()
        times["frame"].clear()
        record_scripted(
            tmp_path,
            root,
            "local/p",
            32,
            8,
            mode="manual",
            preview=False,
            realtime=realtime,
            episodes=2,
            seed=3,
        )
        if realtime:
            assert len(times["tick"]) == len(times["frame"]) == 16
            for episode in range(2):  # each episode's 8 frames reach the writer after its 8th tick
                last_tick = times["tick"][8 * episode + 7]
                assert min(times["frame"][8 * episode : 8 * episode + 8]) > last_tick
        df = recorded_frames(root)
        frames[realtime] = (
            df.drop(columns=[c for c in df.columns if c.startswith(F.IMAGE_PREFIX)]),
            {k: [img["bytes"] for img in df[k]] for k in F.image_keys(True)},
        )
    pd.testing.assert_frame_equal(frames[True][0], frames[False][0])
    assert frames[True][1] == frames[False][1]


def test_a_person_at_wall_clock_speed_gets_one_torch_thread_by_default(tmp_path):
    teleop = ScriptedTeleopConfig(calibration_dir=tmp_path / "c")
    person = RecordConfig(operator="human", teleop=teleop)
    assert person.policy.threads == 1
    assert RecordConfig(operator="human", teleop=teleop, realtime=False).policy.threads is None
    assert RecordConfig(operator="oracle").policy.threads is None
    assert RecordConfig(operator="human", teleop=teleop, policy=PolicyOptions(threads=4)).policy.threads == 4


def test_axis_remap(tmp_path):
    op = T.TeleopOperator(_teleop(tmp_path), speed_mm_s=10.0, axes="-y,x,z")
    op.connect()
    np.testing.assert_allclose(op.act({"pixels": {}}, None).velocity, [1.0, 10.0, 0.0], atol=1e-6)
    with pytest.raises(ValueError, match="three entries"):
        T.parse_axes("x,y")
