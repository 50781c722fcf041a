"""Tiny synthetic LeRobotDataset v3 sets with the project's dataset schema, for the policy tests and benchmarks.

The images are a dark background with a bright square per eye whose position encodes the (synthetic) tip position,
shifted between the eyes (a parallax), so a policy can actually learn ``action`` from them. ``lhi=True`` adds
intervention segments (c = 1, recovery_steps n..1, action = a pull-back velocity).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TASK = "insert the wire into the screw terminal hole"
CAMS = ("observation.images.left", "observation.images.right")
REFS = ("observation.images.left_ref", "observation.images.right_ref")


def features(
    image_size: int = 64, reference_images: bool = False, drop: tuple[str, ...] = (), use_videos: bool = False
) -> dict:
    cam = {
        "dtype": "video" if use_videos else "image",
        "shape": (image_size, image_size, 3),
        "names": ["height", "width", "channels"],
    }
    f32 = lambda n, names=None: {"dtype": "float32", "shape": (n,), "names": names}  # noqa: E731
    feats = {k: dict(cam) for k in CAMS + (REFS if reference_images else ())}
    feats |= {
        "observation.state": f32(3, ["x", "y", "z"]),
        "action": f32(3, ["vx", "vy", "vz"]),
        "observation.executed_action": f32(3, ["vx", "vy", "vz"]),
        "observation.policy_action": f32(3, ["vx", "vy", "vz"]),
        "observation.noise_angles": f32(2, ["alpha", "beta"]),
        "observation.intervention": f32(1),
        "observation.recovery_steps": f32(1),
        "intervention": {"dtype": "bool", "shape": (1,), "names": None},
        "next.reward": f32(1),
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    for k in drop:
        feats.pop(k)
    return feats


def _render(pos: np.ndarray, size: int, shift: float, rng: np.random.Generator) -> np.ndarray:
    img = (rng.random((size, size, 3)) * 40).astype(np.uint8)
    cx = int(np.clip(size / 2 + pos[1] + shift, 4, size - 5))
    cy = int(np.clip(size / 2 + pos[2], 4, size - 5))
    r = max(2, size // 16)
    img[cy - r : cy + r, cx - r : cx + r] = (230, 200, 60)
    return img


def make_dataset(
    root: str | Path,
    n_episodes: int = 4,
    ep_len: int = 12,
    image_size: int = 64,
    reference_images: bool = False,
    lhi: bool = False,
    drop: tuple[str, ...] = (),
    use_videos: bool = False,
    seed: int = 0,
    fps: int = 20,
    repo_id: str = "local/lhi_test",
):
    """Write a finalized dataset under ``root`` (must not exist) and return the LeRobotDataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(seed)
    feats = features(image_size, reference_images, drop, use_videos)
    ds = LeRobotDataset.create(
        repo_id=repo_id,
        fps=fps,
        features=feats,
        root=str(root),
        robot_type="sim_xarm",
        use_videos=use_videos,
        image_writer_threads=0,
    )
    for ep in range(n_episodes):
        pos = rng.uniform(-8, 8, 3).astype(np.float32)
        pos[0] = 0.0
        # one recovery segment per LHI episode, at a random place (episode 0: at the very start)
        seg_len = int(rng.integers(2, 5))
        seg_start = 0 if ep == 0 else int(rng.integers(1, max(2, ep_len - seg_len)))
        ref_l = _render(np.array([0, 30.0, 30.0]), image_size, 2, rng)
        ref_r = _render(np.array([0, 30.0, 30.0]), image_size, -2, rng)
        for t in range(ep_len):
            in_seg = lhi and seg_start <= t < seg_start + seg_len
            c = 1.0 if in_seg else 0.0
            k = float(seg_start + seg_len - t) if in_seg else 0.0
            if in_seg:
                v = np.array([-10.0, 0.0, 0.0], np.float32)
            else:
                v = np.array([10.0, -pos[1], -pos[2]], np.float32).clip(-20, 20)
            frame = {
                "observation.images.left": _render(pos, image_size, 2, rng),
                "observation.images.right": _render(pos, image_size, -2, rng),
                "observation.state": pos.copy(),
                "action": v,
                "observation.executed_action": v,
                "observation.policy_action": np.zeros(3, np.float32),
                "observation.noise_angles": np.zeros(2, np.float32),
                "observation.intervention": np.array([c], np.float32),
                "observation.recovery_steps": np.array([k], np.float32),
                "intervention": np.array([bool(c)]),
                "next.reward": np.array([1.0 if t == ep_len - 1 else 0.0], np.float32),
                "next.done": np.array([t == ep_len - 1]),
                "next.success": np.array([t == ep_len - 1]),
                "task": TASK,
            }
            if reference_images:
                frame["observation.images.left_ref"] = ref_l
                frame["observation.images.right_ref"] = ref_r
            for key in drop:
                frame.pop(key, None)
            ds.add_frame(frame)
            pos = pos + v * 0.05 * np.array([1, 1, 1], np.float32)
        ds.save_episode()
    ds.finalize()
    return ds
