"""`lerobot-lhi render`: a side-by-side stereo MP4 (+ PNG) of one scripted episode: what the paper's operator saw
in the HMD (left | right, optionally the no-wire reference pair below).

    lerobot-lhi render --output=outputs/render/episode.mp4 --seed=0 --lighting=sunny --operator=lhi
    lerobot-lhi render --viewer=true        # the MuJoCo viewer on the same episode, live (needs a display)
    lerobot-lhi render --viewer=true --viewer_camera=left    # ... through the left stereo eye
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import draccus
import numpy as np

from lerobot_lhi.contract import CAMERAS, CONTROL_HZ, GYM_ID, REF_CAMERAS
from lerobot_lhi.errors import UserError, in_range, one_of, run_main
from lerobot_lhi.operators.oracle import OracleOperator
from lerobot_lhi.operators.rollout import rollout
from lerobot_lhi.operators.watch import WatchedStandIn

OPERATORS = ("oracle", "human_like", "blind", "lhi")
VIEWER_CAMERAS = ("free", "left", "right")
# the viewer's free camera: a ~4 cm field of view on the hole and the wire's approach (the model's default free
# camera, from 1.5 model extents off the model's centre, shows the 1.8 mm hole as a speck)
VIEWER_DISTANCE_M = 0.05
MIN_SIZE, MAX_SIZE = 8, 256


@dataclass
class RenderConfig:
    # MP4 to write; a PNG of the frame where the tip is closest to the face goes next to it (same stem)
    output: Path = Path("outputs/render/episode.mp4")
    # episode seed (the scene's random draws: hole angle, grasp offset, start, lighting jitter)
    seed: int = 0
    # lab (curtains, wire attached by hand) | room (no curtains, automatic picking: more posture noise)
    condition: str = "lab"
    # curtain | sunny | cloudy | night | mixed; unset: the condition's (lab: curtain, room: mixed)
    lighting: str | None = None
    # oracle | human_like | blind (ignores the grasp offset: fails) | lhi (a weak stand-in policy that misjudges the
    # tip by ~1 mm, re-aiming after every intervention, + the watching oracle)
    operator: str = "oracle"
    # pixels per camera image in the video (8-256)
    size: int = 256
    # add the no-wire reference pair (L^-1, R^-1) as a second row
    reference_images: bool = False
    # open the MuJoCo viewer on the scene instead of writing a video: the episode plays live, in a loop
    viewer: bool = False
    # the viewer's camera: free (framed on the hole and wire; drag to orbit) | left | right (a stereo eye);
    # in the viewer, [ and ] cycle through the cameras, Esc returns to the free one
    viewer_camera: str = "free"

    def __post_init__(self) -> None:
        from lerobot_lhi.scene.world import CONDITION_CHOICES, LIGHTING_CHOICES

        one_of("--operator", self.operator, OPERATORS)
        one_of("--condition", self.condition, CONDITION_CHOICES)
        if self.lighting is not None:
            one_of("--lighting", self.lighting, LIGHTING_CHOICES)
        in_range("--seed", self.seed, 0, 2**31 - 1, integer=True)
        one_of("--viewer_camera", self.viewer_camera, VIEWER_CAMERAS)
        # 8 px is the smallest tried; at 256 px the two eyes side by side fill the MJCF's 512 px offscreen buffer
        in_range("--size", self.size, MIN_SIZE, MAX_SIZE, integer=True)
        self.output = Path(self.output)
        if self.output.suffix.lower() != ".mp4":
            raise UserError("--output", str(self.output), "a path ending in .mp4 (the PNG goes next to it)")


def _label(frame: np.ndarray, text: str) -> np.ndarray:
    import cv2

    out = np.ascontiguousarray(frame)
    cv2.putText(out, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def write_mp4(frames: list[np.ndarray], path: Path, fps: int) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = w - w % 2, h - h % 2, "yuv420p"
        for f in frames:
            packet = stream.encode(
                av.VideoFrame.from_ndarray(np.ascontiguousarray(f[: h - h % 2, : w - w % 2]), format="rgb24")
            )
            container.mux(packet)
        container.mux(stream.encode())


def make_operator(name: str):
    one_of("--operator", name, OPERATORS)
    if name == "lhi":
        return WatchedStandIn()
    return OracleOperator(human_like=name == "human_like", blind=name == "blind")


def _make_env(**kwargs):
    """The registered env, with its time limit (gymnasium's TimeLimit: the bare class has none of its own)."""
    import gymnasium as gym

    import lerobot_lhi.env  # noqa: F401  (registers the gym id)

    return gym.make(GYM_ID, disable_env_checker=True, **kwargs)


def render_episode(cfg: RenderConfig) -> dict:
    """Roll out one episode and write the MP4 and PNG; returns the episode summary plus the paths."""
    import cv2

    operator = make_operator(cfg.operator)
    env = _make_env(
        image_size=cfg.size,
        render_size=cfg.size,
        condition=cfg.condition,
        lighting=cfg.lighting,
        reference_images=cfg.reference_images,
    )

    def frame(obs: dict, status: str) -> np.ndarray:
        px = obs["pixels"]
        img = np.concatenate([px[c] for c in CAMERAS], axis=1)
        if cfg.reference_images:
            img = np.concatenate([img, np.concatenate([px[c] for c in REF_CAMERAS], axis=1)], axis=0)
        return _label(img, status)

    frames, closest, best = [], None, np.inf
    presses = 0
    for step in rollout(env, operator, cfg.seed):
        if step.t == 0:
            frames.append(frame(step.obs, f"t=0 {env.unwrapped.world.params.lighting}"))
        presses += int(step.command.intervention)
        info = step.info
        flags = " INTERVENTION" if step.command.intervention else ""
        flags += " outside" if info["outside_hole"] else ""
        flags += " bent" if info["wire_bent"] else ""
        frames.append(frame(step.next_obs, f"t={(step.t + 1) / CONTROL_HZ:.2f}s{flags}"))
        gap = abs(env.unwrapped.scene_state().tip_in_block[0])
        if gap < best:
            best, closest = gap, frames[-1]
    outcome = "success" if info["is_success"] else f"failure: {info['failure']}"
    frames += [_label(frames[-1], outcome)] * CONTROL_HZ  # hold the last frame for a second
    write_mp4(frames, cfg.output, CONTROL_HZ)
    png = cfg.output.with_suffix(".png")
    cv2.imwrite(str(png), cv2.cvtColor(closest if closest is not None else frames[0], cv2.COLOR_RGB2BGR))
    env.close()
    return {
        "mp4": str(cfg.output),
        "png": str(png),
        "frames": len(frames),
        "steps": step.t + 1,
        "outcome": outcome,
        "intervention_steps": presses,
    }


def frame_viewer_camera(cam, model, camera: str = "free") -> None:
    """Point a viewer's ``MjvCamera`` at the scene: ``free`` looks at the hole and the wire from the stereo rig's
    side; ``left`` / ``right`` are the stereo eyes (fixed cameras)."""
    import mujoco

    from lerobot_lhi.scene.cameras import RIG_DIRECTION, RIG_TARGET

    if camera not in VIEWER_CAMERAS:
        raise ValueError(f"--viewer_camera must be one of {VIEWER_CAMERAS}, got {camera!r}")
    if camera == "free":
        forward = -RIG_DIRECTION / np.linalg.norm(RIG_DIRECTION)  # from the rig to the hole
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = RIG_TARGET
        cam.distance = VIEWER_DISTANCE_M
        cam.azimuth = float(np.degrees(np.arctan2(forward[1], forward[0])))
        cam.elevation = float(np.degrees(np.arcsin(forward[2])))
    else:
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = model.camera(camera).id


def open_viewer(cfg: RenderConfig) -> None:
    """The MuJoCo viewer on an episode driven by ``--operator``, played at the control rate; when it ends, the next
    seed's episode starts. Close the window to quit."""
    import mujoco.viewer

    if not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
        raise UserError(
            "--viewer=true needs a display (DISPLAY is not set)", fix="run it on a desktop session"
        )
    operator = make_operator(cfg.operator)
    # the viewer draws: no offscreen cameras
    env = _make_env(condition=cfg.condition, lighting=cfg.lighting, render_images=False)
    # one model for every episode (reset re-poses)
    model, data = env.unwrapped.world.model, env.unwrapped.world.data
    seed = cfg.seed
    # (joints, controls: none here)
    with mujoco.viewer.launch_passive(model, data, show_right_ui=False) as viewer:
        with viewer.lock():
            frame_viewer_camera(viewer.cam, model, cfg.viewer_camera)
        while viewer.is_running():
            steps = rollout(env, operator, seed)
            while viewer.is_running():
                tick = time.monotonic()
                with viewer.lock():
                    step = next(steps, None)  # the first one resets the env to this seed's episode
                if step is None:
                    break
                viewer.sync()
                time.sleep(max(0.0, 1.0 / CONTROL_HZ - (time.monotonic() - tick)))
            seed += 1
    env.close()


def main(argv: list[str] | None = None) -> dict | None:
    """``lerobot-lhi render``: parse ``argv`` (default: ``sys.argv[1:]``), write the video (or open the viewer)."""
    args = sys.argv[1:] if argv is None else list(argv)
    cfg = draccus.parse(RenderConfig, args=args, prog="lerobot-lhi render")
    if cfg.viewer:
        open_viewer(cfg)
        return None
    summary = render_episode(cfg)
    print(
        f"wrote {summary['mp4']} ({summary['frames']} frames) and {summary['png']}: {summary['outcome']}"
        f" after {summary['steps']} steps"
    )
    return summary


if __name__ == "__main__":
    run_main("lerobot-lhi render", main, sys.argv[1:])
