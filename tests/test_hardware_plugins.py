"""The paper's hardware as LeRobot plugins, each against a fake of its SDK or device (tests/fakes/): the xArm6 in
Cartesian velocity mode (modes, units, watchdog, speed limit, workspace box, errors, clean stop), the ZED mini
from a side-by-side video file (split, rectification from a calibration file, ROI), the Geomagic Touch (stylus
velocity, button, servo thread, missing runtime); then a manual recording on all three through LeRobot's
factories and `lerobot-lhi record`."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

FAKES = Path(__file__).parent / "fakes"


@pytest.fixture
def fake_sdks(monkeypatch):
    monkeypatch.syspath_prepend(str(FAKES))
    for name in [m for m in sys.modules if m.split(".")[0] in ("xarm", "pyOpenHaptics")]:
        monkeypatch.delitem(sys.modules, name)
    import pyOpenHaptics.hd as hd
    import xarm.wrapper as xw

    monkeypatch.setattr(xw, "instances", [])
    return xw, hd


def _xarm(**kw):
    from lerobot.robots import make_robot_from_config

    from lerobot_lhi.robots.config_xarm6 import LHIXArm6Config

    return make_robot_from_config(LHIXArm6Config(id="test", **kw))


# --- xArm6 -------------------------------------------------------------------------------------------------------
def test_xarm_velocity_mode_units_and_watchdog(fake_sdks):
    xw, _ = fake_sdks
    robot = _xarm(control_hz=20.0)
    robot.connect()
    arm = xw.instances[0]
    assert arm.port == "192.168.1.200" and arm.default_is_radian is False
    assert (arm.enabled, arm.mode, arm.state) == (True, 5, 0)
    obs = robot.get_observation()
    assert obs == {"x.pos": 300.0, "y.pos": 0.0, "z.pos": 200.0}
    sent = robot.send_action({"x.vel": 10.0, "y.vel": -5.0, "z.vel": 0.0})
    assert sent == {"x.vel": 10.0, "y.vel": -5.0, "z.vel": 0.0}
    speeds, kw = arm.velocity_commands()[-1]
    assert speeds == [10.0, -5.0, 0.0, 0.0, 0.0, 0.0]  # mm/s, base frame, no rotation
    assert kw == {"is_radian": False, "is_tool_coord": False, "duration": pytest.approx(0.05)}
    # the watchdog: no further command (a killed process) -> the arm has stopped one period later
    time.sleep(0.3)
    moved = robot.get_observation()["x.pos"] - 300.0
    assert moved == pytest.approx(10.0 * 0.05, abs=0.05)  # 0.5 mm, not the 3 mm of 0.3 s at 10 mm/s
    robot.disconnect()
    names = arm.names()
    assert names[-3:] == ["set_state", "get_err_warn_code", "disconnect"]
    assert arm.velocity_commands()[-1][0] == [0.0] * 6 and arm.state == 4 and not arm.connected
    assert not robot.is_connected


def test_xarm_speed_limit_and_workspace(fake_sdks):
    xw, _ = fake_sdks
    robot = _xarm(
        max_speed_mm_s=20.0, workspace_min_mm=[200.0, -50.0, 100.0], workspace_max_mm=[300.4, 50.0, 300.0]
    )
    robot.connect()
    arm = xw.instances[0]
    # 50 mm/s -> scaled to 20, direction kept
    sent = robot.send_action({"x.vel": -30.0, "y.vel": 40.0, "z.vel": 0.0})
    assert np.allclose([sent["x.vel"], sent["y.vel"]], [-12.0, 16.0]) and robot.tripped["speed"] == 1
    # tip at x = 300 mm, wall at 300.4: +x for one 50 ms period would cross it -> zeroed, -x and y still pass
    sent = robot.send_action({"x.vel": 10.0, "y.vel": 5.0, "z.vel": 0.0})
    assert sent == {"x.vel": 0.0, "y.vel": 5.0, "z.vel": 0.0} and robot.tripped["workspace"] == 1
    assert arm.velocity_commands()[-1][0][:3] == [0.0, 5.0, 0.0]
    assert robot.send_action({"x.vel": -10.0, "y.vel": 0.0, "z.vel": 0.0})["x.vel"] == -10.0
    with pytest.raises(ValueError, match="finite"):
        robot.send_action({"x.vel": float("inf"), "y.vel": 0.0, "z.vel": 0.0})
    robot.disconnect()


def test_xarm_sdk_error_stops_the_arm(fake_sdks):
    xw, _ = fake_sdks
    from lerobot_lhi.robots.xarm6 import XArmError

    robot = _xarm()
    robot.connect()
    arm = xw.instances[0]
    robot.send_action({"x.vel": 5.0, "y.vel": 0.0, "z.vel": 0.0})
    arm.fail["vc_set_cartesian_velocity"] = 31  # e.g. a collision
    with pytest.raises(XArmError, match="code 31"):
        robot.send_action({"x.vel": 5.0, "y.vel": 0.0, "z.vel": 0.0})
    assert arm.velocity_commands()[-1][0] == [0.0] * 6 and arm.state == 4
    robot.disconnect()


def test_xarm_refuses_an_arm_in_error_and_goes_home(fake_sdks, monkeypatch):
    xw, _ = fake_sdks
    from lerobot_lhi.robots.xarm6 import XArmError

    orig = xw.XArmAPI.__init__

    def in_error(self, *a, **k):
        orig(self, *a, **k)
        self.error_code = 22

    monkeypatch.setattr(xw.XArmAPI, "__init__", in_error)
    robot = _xarm()
    with pytest.raises(XArmError, match="in error 22"):
        robot.connect()
    assert not robot.is_connected and not xw.instances[-1].connected
    robot = _xarm(clear_errors=True, home_mm=[350.0, 0.0, 250.0], home_noise_mm=2.0)
    robot.connect()
    arm = xw.instances[-1]
    robot.new_episode(seed=5)
    home = np.array(arm.calls[[n for n, *_ in arm.calls].index("set_position")][1][:3])
    assert np.all(np.abs(home - [350.0, 0.0, 250.0]) <= 2.0) and np.any(home != [350.0, 0.0, 250.0])
    assert (arm.mode, arm.state) == (5, 0)  # back in velocity mode
    robot.new_episode(seed=5)
    assert np.allclose(arm.tip, home)  # same seed, same p_noise
    robot.disconnect()
    with pytest.raises(ConnectionError, match="no connection"):
        _xarm(ip="10.0.0.0").connect()


def test_xarm_without_its_sdk_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "xarm", None)
    monkeypatch.setitem(sys.modules, "xarm.wrapper", None)
    with pytest.raises(ImportError, match=r"pip install 'lerobot_policy_lhi\[xarm\]'"):
        _xarm().connect()


# --- ZED mini ----------------------------------------------------------------------------------------------------
VGA = (672, 376)


def _calibration(path: Path, right_cy_offset: float = 0.0) -> Path:
    eye = "fx=350.0\nfy=350.0\ncx=336.0\ncy={cy}\nk1=0.0\nk2=0.0\np1=0.0\np2=0.0\nk3=0.0\n"
    path.write_text(
        f"[LEFT_CAM_VGA]\n{eye.format(cy=188.0)}\n[RIGHT_CAM_VGA]\n{eye.format(cy=188.0 + right_cy_offset)}\n"
        "[STEREO]\nBaseline=63.0\nTY=0.0\nTZ=0.0\nCV_VGA=0.0\nRX_VGA=0.0\nRZ_VGA=0.0\n"
    )
    return path


def _sbs_video(path: Path, left_row: int, right_row: int, frames: int = 4) -> Path:
    """A side-by-side VGA stream: a bright horizontal bar per eye at the given rows, a bright square on the left."""
    import cv2

    w, h = VGA
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (2 * w, h))
    for _ in range(frames):
        img = np.zeros((h, 2 * w, 3), np.uint8)
        img[left_row - 2 : left_row + 3, 100:600] = 255
        img[right_row - 2 : right_row + 3, w + 100 : w + 600] = 255
        img[50:70, 300:320] = (0, 0, 255)  # red (BGR) square, left eye only
        out.write(img)
    out.release()
    return path


def _camera(tmp_path, video, calib, **kw):
    from lerobot.cameras.utils import make_cameras_from_configs

    from lerobot_lhi.robots.cameras.config_zed_mini import ZedMiniCameraConfig

    cfg = ZedMiniCameraConfig(index_or_path=str(video), calibration_file=str(calib), resolution="VGA", **kw)
    cam = make_cameras_from_configs({"stereo": cfg})["stereo"]
    cam.connect(warmup=False)
    return cam


def _bar_row(img: np.ndarray) -> float:
    prof = img[..., 1].astype(float).mean(axis=1)
    return float((prof * np.arange(len(prof))).sum() / prof.sum())


def test_zed_split_rectify_and_roi(tmp_path):
    video = _sbs_video(tmp_path / "sbs.avi", left_row=200, right_row=210)
    cam = _camera(tmp_path, video, _calibration(tmp_path / "SN1.conf"), output_size=0)
    left, right = cam.read_pair()
    assert left.shape == right.shape == (376, 672, 3) and left.dtype == np.uint8
    assert left[60, 310, 0] > 200 and left[60, 310, 2] < 60 and right[60, 310].max() < 60  # split, BGR -> RGB
    assert abs(_bar_row(left) - 200) < 1.5 and abs(_bar_row(right) - 210) < 1.5  # identity calibration
    cam.disconnect()
    # a right eye whose optical centre sits 10 px lower: rectification brings its rows onto the left's
    cam = _camera(tmp_path, video, _calibration(tmp_path / "SN2.conf", right_cy_offset=10.0), output_size=0)
    left, right = cam.read_pair()
    assert abs(_bar_row(left) - _bar_row(right)) < 1.5
    cam.disconnect()
    cam = _camera(
        tmp_path, video, _calibration(tmp_path / "SN1.conf"), roi=[280, 20, 120, 120], output_size=64
    )
    left, right = cam.read_pair()
    assert left.shape == (64, 64, 3) and cam.read().shape == (64, 128, 3)
    assert left[..., 0].max() > 200  # the red square is inside the ROI
    cam.disconnect()


def test_zed_errors(tmp_path):
    from lerobot_lhi.robots.cameras.config_zed_mini import ZedMiniCameraConfig

    video = _sbs_video(tmp_path / "sbs.avi", 100, 100, frames=1)
    with pytest.raises(FileNotFoundError, match="SN<serial>.conf"):
        _camera(tmp_path, video, tmp_path / "missing.conf")
    with pytest.raises(ValueError, match="outside"):
        _camera(tmp_path, video, _calibration(tmp_path / "c.conf"), roi=[600, 0, 100, 100])
    with pytest.raises(ValueError, match="side by side"):
        ZedMiniCameraConfig(resolution="HD", width=1280, height=720)
    cam = _camera(tmp_path, video, _calibration(tmp_path / "c.conf"))
    cam.read()
    with pytest.raises(RuntimeError, match="no frame"):
        cam.read()
    cam.disconnect()


# --- Geomagic Touch ----------------------------------------------------------------------------------------------
def _touch(**kw):
    from lerobot.teleoperators import make_teleoperator_from_config

    from lerobot_lhi.robots.teleoperators.config_geomagic_touch import GeomagicTouchConfig

    return make_teleoperator_from_config(GeomagicTouchConfig(id="test", **kw))


def test_touch_velocity_button_and_servo_thread(fake_sdks, monkeypatch):
    from lerobot.teleoperators.utils import TeleopEvents

    _, hd = fake_sdks
    # stylus: 30 mm/s towards the user (+z) with a tremor of 1 mm/s; the front button as the test presses it
    buttons = {"held": 0}
    monkeypatch.setattr(hd, "script", lambda t: ([1.0, 0.0, 30.0], buttons["held"]))
    touch = _touch(axes="-z,x,y", scale=0.5, max_speed_mm_s=12.0)
    touch.connect()
    try:
        a = touch.get_action()
        assert a == {"x.vel": -12.0, "y.vel": 0.5, "z.vel": 0.0, "button": 0.0}  # -z*0.5 = -15 -> clamp -12
        assert touch.get_teleop_events()[TeleopEvents.IS_INTERVENTION] is False
        buttons["held"] = 1
        time.sleep(0.02)  # the servo thread picks it up
        assert touch.get_action()["button"] == 1.0 and touch.get_teleop_events()[TeleopEvents.IS_INTERVENTION]
        frames = hd.frames
        time.sleep(0.05)
        assert hd.frames > frames  # the servo thread runs on its own
        monkeypatch.setattr(hd, "script", lambda t: ([1.0, 1.0, 0.5], 2))  # tremor only, rear button
        time.sleep(0.02)
        a = touch.get_action()
        # deadband; button 2 not mapped
        assert a["x.vel"] == a["y.vel"] == a["z.vel"] == 0.0 and a["button"] == 0.0
        assert touch.get_teleop_events()[TeleopEvents.SUCCESS] is False
        touch.config.success_button = 2
        assert touch.get_teleop_events()[TeleopEvents.SUCCESS] is True
    finally:
        touch.disconnect()
    assert not touch.is_connected
    with pytest.raises(RuntimeError, match="not connected"):
        touch.get_action()
    with pytest.raises(ConnectionError, match="could not open"):
        _touch(device_name="missing").connect()


def test_touch_stalled_device_is_refused(fake_sdks, monkeypatch):
    touch = _touch(stale_s=0.05)
    touch.connect()
    touch.device.close()  # the servo loop stops delivering
    time.sleep(0.1)
    with pytest.raises(RuntimeError, match="stalled"):
        touch.get_action()
    touch.disconnect()


def test_touch_without_openhaptics_runtime_says_so(tmp_path, monkeypatch):
    pkg = tmp_path / "pyOpenHaptics"
    pkg.mkdir()
    # what pyopenhaptics does at import when libHD.so is not installed: ctypes.CDLL raises OSError
    (pkg / "__init__.py").write_text(
        "raise OSError('libHD.so: cannot open shared object file: No such file')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in [m for m in sys.modules if m.startswith("pyOpenHaptics")]:
        monkeypatch.delitem(sys.modules, name)
    from lerobot_lhi.robots.teleoperators.geomagic_touch import OpenHapticsMissing

    with pytest.raises(OpenHapticsMissing, match="OpenHaptics runtime is missing"):
        _touch().connect()
    monkeypatch.setitem(sys.modules, "pyOpenHaptics", None)
    with pytest.raises(OpenHapticsMissing, match=r"\[touch\]"):
        _touch().connect()


# --- all three through `lerobot-lhi record` ----------------------------------------------------------------------
def test_manual_recording_on_fake_hardware(fake_sdks, tmp_path, monkeypatch):
    """xArm6 + ZED mini + Touch: the stylus pushes +x until the tip passes p_end; Algorithm 1's noise rotates it."""
    from lerobot_lhi.recording import features as F
    from lerobot_lhi.recording.record import main as record_main

    _, hd = fake_sdks
    monkeypatch.setattr(hd, "script", lambda t: ([0.0, 0.0, -10.0], 0))  # -z (away from the user) = robot +x
    video = _sbs_video(tmp_path / "sbs.avi", 200, 200, frames=200)
    calib = _calibration(tmp_path / "SN.conf")
    summary = record_main(
        [
            "--mode=manual",
            "--robot.type=lhi_xarm6",
            f"--robot.stereo.index_or_path={video}",
            f"--robot.stereo.calibration_file={calib}",
            "--robot.stereo.resolution=VGA",
            "--robot.stereo.output_size=64",
            "--robot.stereo.warmup_frames=0",
            "--robot.home_mm=[300,0,200]",
            "--teleop.type=geomagic_touch",
            "--robot_loop.p_end_mm=303",
            "--robot_loop.fps=50",
            "--noise.episode_probability=1",
            "--noise.p_occurrence=0.5",
            "--episodes=2",
            f"--dataset.root={tmp_path / 'ds'}",
            "--dataset.storage=image",
            "--progress=false",
        ]
    )
    assert summary.episodes == 2 and summary.noise_events > 0
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/x", root=tmp_path / "ds")
    assert ds.meta.robot_type == "lhi_xarm6"
    h = ds.hf_dataset.with_format("numpy")
    action, executed, state = (np.stack(h[k]) for k in (F.ACTION, F.EXECUTED_ACTION, F.STATE))
    np.testing.assert_allclose(action, np.tile([10.0, 0.0, 0.0], (len(action), 1)))  # the clean command
    assert np.allclose(np.linalg.norm(executed, axis=1), 10.0, atol=1e-3) and not np.allclose(
        executed, action
    )
    assert state[:, 0].max() < 303.5 and np.stack(h[F.DONE]).sum() == 2
    assert ds[0]["observation.images.left"].shape == (3, 64, 64)
