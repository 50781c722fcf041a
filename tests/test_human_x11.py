"""A person at the keyboard, for real: ``lerobot-lhi record --operator=human --teleop.type=keyboard_ee`` on an X
server (Xvfb), its keys pressed with xdotool (XTEST events, which pynput receives as a keyboard's)."""

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lerobot_lhi.recording import features as F

sys.path.insert(0, str(Path(__file__).parent))
from x11_fixtures import lerobot_lhi, missing_x_tools, start_xvfb, stop_xvfb, xdotool  # noqa: E402

WINDOW = "lerobot-lhi: operator view"
SPEED = 10.0  # mm/s, --teleop_speed's default
DT = 0.05  # s per control step (20 Hz)
# keyboard_ee in LHI mode: a held movement key is the intervention button, the arrows drive while it is held
PRESSES = (("Up", 0.8, [SPEED, 0, 0]), ("Left", 0.5, [0, SPEED, 0]), ("Down", 0.6, [-SPEED, 0, 0]))


@pytest.fixture(scope="module")
def x_display():
    missing = missing_x_tools()
    if missing:
        pytest.skip(
            f"no X server for the keyboard test: {' and '.join(missing)} not found "
            "(Debian: apt-get install xvfb xdotool; .ci/run installs them)"
        )
    xvfb, display = start_xvfb()
    if display is None:
        pytest.skip("Xvfb did not start")
    yield display
    stop_xvfb(xvfb)


def test_keyboard_drives_the_sim_and_labels_interventions(x_display, tmp_path):
    if importlib.util.find_spec("pynput") is None:
        pytest.skip("LeRobot's keyboard teleoperator needs pynput: pip install -e '.[keyboard]'")
    if importlib.util.find_spec("tkinter") is None:
        pytest.skip("the operator preview needs Tk (Debian: apt-get install python3-tk)")
    from act_fixtures import save_untrained_act
    from PIL import ImageGrab

    weak = save_untrained_act(tmp_path / "weak", 64)
    root, summary_path = tmp_path / "ds", tmp_path / "summary.json"
    cmd = [
        *lerobot_lhi(),
        "record",
        "--mode=lhi",
        "--operator=human",
        "--teleop.type=keyboard_ee",
        f"--policy.path={weak}",
        "--episodes=1",
        "--env.image_size=64",
        "--env.max_episode_steps=200",
        f"--dataset.root={root}",
        "--dataset.storage=image",
        f"--summary_path={summary_path}",
        "--progress=false",
        "--preview_reference=true",
    ]
    proc = subprocess.Popen(
        cmd,
        env={**os.environ, "DISPLAY": x_display},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        # opens at the episode start
        window = xdotool(x_display, "search", "--sync", "--name", WINDOW).split()[0]
        time.sleep(0.3)
        for key, hold, _ in PRESSES:
            xdotool(x_display, "keydown", key)
            time.sleep(hold)
            if key == "Down":  # the preview while the button is held
                shot = np.asarray(ImageGrab.grab(xdisplay=x_display).convert("RGB"))
                geometry = dict(
                    line.split("=")
                    for line in xdotool(x_display, "getwindowgeometry", "--shell", window).split()
                )
            xdotool(x_display, "keyup", key)
            time.sleep(0.8)  # a release the 20 Hz loop sees even when a loaded machine makes it late
        out, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    summary = json.loads(summary_path.read_text())

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/x", root=root)
    assert ds.num_episodes == 1 and ds.num_frames == summary["frames"]
    left = ds[0][F.IMAGE_PREFIX + "left"]
    assert tuple(left.shape) == (3, 64, 64) and float(left.std()) > 0  # what the policy sees, not the preview
    df = ds.hf_dataset.with_format("numpy")
    state, action = np.stack(df[F.STATE]), np.stack(df[F.ACTION])
    executed = np.stack(df[F.EXECUTED_ACTION])
    c = np.stack(df[F.INTERVENTION_LABEL]).reshape(-1)
    steps = np.stack(df[F.RECOVERY_STEPS]).reshape(-1)

    assert summary["intervention_frames"] == int(c.sum()) and (steps[c == 0] == 0).all()
    # the summary says how well the loop kept 20 Hz (how well depends on the machine's load: not asserted)
    pace, shortest = summary["pacing"], min(hold for _, hold, _ in PRESSES)
    assert (
        pace["hz"] == 20
        and pace["frames"] == summary["frames"]
        and 0 <= pace["late_frames"] <= pace["frames"]
    )
    assert f"control loop 20 Hz: {pace['late_frames']}/{pace['frames']} frames late" in out
    # e.g. beside the other pytest-xdist worker on a slow instance
    if pace["worst_late_ms"] >= 1000 * shortest:
        pytest.skip(
            f"the loop stalled for {pace['worst_late_ms']} ms, longer than the shortest key press "
            f"({shortest} s), which the teleoperator's key state then never shows; run this module alone"
        )
    # one intervention segment per key press, in order, each driving the tip the way its key says
    edges = np.flatnonzero(np.diff(np.concatenate([[0], c, [0]])))
    segments = list(zip(edges[::2], edges[1::2], strict=True))
    assert len(segments) == len(PRESSES), (segments, out)
    assert summary["interventions"] == len(PRESSES)
    for (start, end), (key, hold, v) in zip(segments, PRESSES, strict=True):
        n = end - start
        # at most the held time's ticks; fewer when a loaded machine makes the loop late (its speed is benchmarked)
        assert 2 <= n <= hold / DT + 4, (key, n)
        np.testing.assert_allclose(action[start:end], np.tile(v, (n, 1)), err_msg=key)
        np.testing.assert_allclose(executed[start:end], action[start:end], err_msg=key)  # the person drives
        np.testing.assert_allclose(state[end] - state[start], np.asarray(v) * DT * n, atol=1e-3, err_msg=key)
        np.testing.assert_array_equal(steps[start:end], np.arange(n, 0, -1))  # recovery steps n, n-1, ..., 1

    # the preview: red banner while pressed, both eyes at the render size (128 px) zoomed 3x, no-wire pair below
    x, y, w, h = (int(geometry[k]) for k in ("X", "Y", "WIDTH", "HEIGHT"))
    view = shot[y : y + h, x : x + w].astype(int)
    assert (w, h) == (2 * 128 * 3, 26 + 2 * 128 * 3)
    banner = view[5:20, 10:-10]
    assert (np.abs(banner - [200, 30, 30]).sum(-1) < 30).mean() > 0.5
    # 3x nearest zoom of the 128 px render: each aligned 3x3 block is one pixel (inside the red frame, from 6 px in)
    live = view[26 + 6 : 26 + 384 - 6, 6:-6]
    blocks = live.reshape(live.shape[0] // 3, 3, live.shape[1] // 3, 3, 3)
    assert (blocks.max(axis=(1, 3)) == blocks.min(axis=(1, 3))).all()
    px = blocks[:, 0, :, 0]  # the render-size image back
    assert px.std() > 5
    # neighbouring rows differ: not a 64 px upscale
    assert (px[0::2] != px[1::2]).any(axis=(1, 2)).mean() > 0.5
    from PIL import Image

    Image.fromarray(view.astype(np.uint8)).save(tmp_path / "operator_preview.png")


def test_viewer_opens_framed_on_the_hole_and_wire(x_display):
    from PIL import ImageGrab

    proc = subprocess.Popen(
        [*lerobot_lhi(), "render", "--viewer=true"],
        env={**os.environ, "DISPLAY": x_display},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        window = xdotool(x_display, "search", "--sync", "--name", "MuJoCo").split()[0]
        # wait for drawn frames: a loaded machine can take seconds before the first one
        deadline = time.monotonic() + 60
        while True:
            time.sleep(1.0)
            assert proc.poll() is None, proc.communicate()[0]
            geometry = dict(
                line.split("=") for line in xdotool(x_display, "getwindowgeometry", "--shell", window).split()
            )
            shot = np.asarray(ImageGrab.grab(xdisplay=x_display).convert("RGB")).astype(int)
            x, y, w, h = (int(geometry[k]) for k in ("X", "Y", "WIDTH", "HEIGHT"))
            view = shot[y : y + h, x + w // 3 : x + w]  # right of the viewer's left panel
            r, g, b = view[..., 0], view[..., 1], view[..., 2]
            block = (g > r + 30) & (g > b + 20)  # the green terminal block
            wire = (r > g + 40) & (r > b + 60)  # the orange wire
            if block.mean() > 0.04 or time.monotonic() > deadline:
                break
    finally:
        proc.terminate()
        proc.wait(30)
    # framed: the block fills a good part of the view (with the model's default free camera: < 0.01 %)
    assert block.mean() > 0.04, block.mean()
    assert wire.sum() > 200


@pytest.mark.parametrize("camera", ["free", "left", "right"])
def test_viewer_camera_choices(camera):
    import mujoco

    from lerobot_lhi.experiments.render import VIEWER_DISTANCE_M, frame_viewer_camera
    from lerobot_lhi.scene.cameras import RIG_TARGET
    from lerobot_lhi.scene.world import WireWorld

    model, cam = WireWorld().model, mujoco.MjvCamera()
    frame_viewer_camera(cam, model, camera)
    if camera == "free":
        assert cam.type == mujoco.mjtCamera.mjCAMERA_FREE and cam.distance == VIEWER_DISTANCE_M
        np.testing.assert_allclose(cam.lookat, RIG_TARGET)
        assert cam.elevation < 0  # from above, as the stereo rig looks
    else:
        assert cam.type == mujoco.mjtCamera.mjCAMERA_FIXED and cam.fixedcamid == model.camera(camera).id
    with pytest.raises(ValueError, match="viewer_camera"):
        frame_viewer_camera(cam, model, "top")


def test_preview_leaves_the_recorded_frames_unchanged(x_display, tmp_path, monkeypatch):
    """The preview shows the env's own render-size pair and no-wire pair and renders nothing itself, so the
    recorded frames (per-frame sensor noise included) are exactly those of a run without it."""
    if importlib.util.find_spec("tkinter") is None:
        pytest.skip("the operator preview needs Tk (Debian: apt-get install python3-tk)")
    import lerobot.teleoperators as lt

    sys.path.insert(0, str(Path(__file__).parent))
    from test_teleop_adapter import ScriptedTeleop, record_scripted, recorded_frames

    monkeypatch.setenv("DISPLAY", x_display)
    monkeypatch.setattr(lt, "make_teleoperator_from_config", lambda c: ScriptedTeleop(c))
    images = {}
    for preview in (True, False):
        root = tmp_path / f"preview_{preview}"
        record_scripted(
            tmp_path,
            root,
            "local/p",
            64,
            15,
            mode="manual",
            preview=preview,
            preview_reference=True,
            realtime=False,
            episodes=1,
            seed=5,
        )
        df = recorded_frames(root)
        images[preview] = {k: [img["bytes"] for img in df[k]] for k in F.image_keys(True)}
    assert len(images[True][F.IMAGE_PREFIX + "left"]) == 15
    assert images[True] == images[False]
