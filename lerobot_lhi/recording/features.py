"""The ONE dataset schema shared by manual (Algorithm 1) and LHI (Algorithm 2) recordings.

Both modes write exactly the same features, so manual and LHI sets merge. Label columns are named
``observation.*`` on purpose (docs/DESIGN.md): they survive lerobot-train's preprocessor in
fresh, ``--policy.path`` and ``--resume`` runs; a policy pops them from ``config.input_features``
(:data:`LABEL_KEYS` lists them). ``intervention`` (bool) is the column LeRobot's DAgger tools write.

==================================  =========  =======  ===========================================================
key                                 dtype      shape    meaning
==================================  =========  =======  ===========================================================
observation.images.left / right     image|video (S,S,3) stereo pair, HWC uint8 (S = env image_size)
observation.images.left_ref / _ref  image|video (S,S,3) no-wire reference images (only with reference_images)
observation.state                   float32    (3,)     tip position, mm, world frame (+x = insertion)
action                              float32    (3,)     the operator's command v_t, mm/s (the clean label)
observation.executed_action         float32    (3,)     what moved the robot: M_t v_t (manual), o_ins or v_t (LHI)
observation.policy_action           float32    (3,)     the weak policy's insertion action o_ins (zeros in manual)
observation.noise_angles            float32    (2,)     α_t, β_t in rad (zeros in LHI)
observation.intervention            float32    (1,)     c_t ∈ {0, 1} (0 everywhere in manual)
observation.recovery_steps          float32    (1,)     steps remaining in the intervention segment (labels.py)
intervention                        bool       (1,)     same as c_t (LeRobot's DAgger column)
next.reward                         float32    (1,)     1.0 on the successful last frame, else 0
next.done                           bool       (1,)     True on the last frame of the episode
next.success                        bool       (1,)     True on the last frame of a successful episode
==================================  =========  =======  ===========================================================
"""

from __future__ import annotations

# the keys come from the contract; re-exported so the recording layer reads them as F.<NAME>
from lerobot_lhi.contract import (  # noqa: F401
    ACTION,
    CAMERAS,
    DONE,
    EXECUTED_ACTION,
    IMAGE_PREFIX,
    INTERVENTION,
    INTERVENTION_LABEL,
    LABEL_KEYS,
    NOISE_ANGLES,
    POLICY_ACTION,
    RECOVERY_STEPS,
    REF_CAMERAS,
    REWARD,
    STATE,
    SUCCESS,
    TASK,
)

ROBOT_TYPE = "wire_insertion_sim"

_XYZ = ["x", "y", "z"]
_VXYZ = ["vx", "vy", "vz"]


def camera_names(reference_images: bool = True) -> tuple[str, ...]:
    return CAMERAS + (REF_CAMERAS if reference_images else ())


def image_keys(reference_images: bool = True) -> list[str]:
    return [IMAGE_PREFIX + c for c in camera_names(reference_images)]


def dataset_features(image_size: int = 64, reference_images: bool = True, use_videos: bool = True) -> dict:
    """Feature spec for ``LeRobotDataset.create(features=...)``."""
    cam = {
        "dtype": "video" if use_videos else "image",
        "shape": (image_size, image_size, 3),
        "names": ["height", "width", "channels"],
    }
    feats = {k: dict(cam) for k in image_keys(reference_images)}
    feats.update(
        {
            STATE: {"dtype": "float32", "shape": (3,), "names": list(_XYZ)},
            ACTION: {"dtype": "float32", "shape": (3,), "names": list(_VXYZ)},
            EXECUTED_ACTION: {"dtype": "float32", "shape": (3,), "names": list(_VXYZ)},
            POLICY_ACTION: {"dtype": "float32", "shape": (3,), "names": list(_VXYZ)},
            NOISE_ANGLES: {"dtype": "float32", "shape": (2,), "names": ["alpha", "beta"]},
            INTERVENTION_LABEL: {"dtype": "float32", "shape": (1,), "names": None},
            RECOVERY_STEPS: {"dtype": "float32", "shape": (1,), "names": None},
            INTERVENTION: {"dtype": "bool", "shape": (1,), "names": None},
            REWARD: {"dtype": "float32", "shape": (1,), "names": None},
            DONE: {"dtype": "bool", "shape": (1,), "names": None},
            SUCCESS: {"dtype": "bool", "shape": (1,), "names": None},
        }
    )
    return feats


def schema_signature(features: dict) -> dict:
    """``{key: (dtype-class, shape)}`` with image/video folded together: used to check a dataset on --resume."""
    out = {}
    for k, ft in features.items():
        if k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            continue
        dtype = "visual" if ft["dtype"] in ("image", "video") else ft["dtype"]
        out[k] = (dtype, tuple(ft["shape"]))
    return out


FEATURE_DESCRIPTIONS = {
    IMAGE_PREFIX
    + "left": "left camera of the stereo pair (HWC uint8; the operator's HMD view and the policy input)",
    IMAGE_PREFIX + "right": "right camera of the stereo pair (63 mm baseline, parallel axes)",
    IMAGE_PREFIX
    + "left_ref": "left no-wire reference image of the episode (the scene rendered without the wire)",
    IMAGE_PREFIX + "right_ref": "right no-wire reference image of the episode",
    STATE: "tip (gripper) position, mm, world frame, +x = insertion direction",
    ACTION: "the operator's command v_t, tip velocity in mm/s: the clean label (Alg. 1 l.13, Alg. 2 l.18)",
    EXECUTED_ACTION: "what actually moved the robot, mm/s: M_t v_t (manual) or o_ins / v_t (LHI)",
    POLICY_ACTION: "the weak policy's insertion action o_ins, mm/s (zeros in manual sets)",
    NOISE_ANGLES: "triangular rotation-noise angles (alpha_t, beta_t) in rad, M = R_z(alpha) R_y(beta) (zeros in LHI)",
    INTERVENTION_LABEL: "action label c_t in {0, 1}: 1 while the operator holds the intervention button (recovery)",
    RECOVERY_STEPS: "steps remaining in the current intervention segment (n, n-1, ..., 1), 0 outside",
    INTERVENTION: "same as c_t as a bool: the column LeRobot's DAgger (lerobot-rollout) writes",
    REWARD: "1.0 on the last frame of a successful insertion, else 0",
    DONE: "True on the last frame of the episode",
    SUCCESS: "True on the last frame of a successful insertion",
}


def features_markdown(features: dict) -> str:
    """A Markdown table of ``features`` (dataset info form) with the descriptions above."""
    rows = ["| feature | dtype | shape | meaning |", "|---|---|---|---|"]
    for key, ft in features.items():
        if key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            continue
        rows.append(
            f"| `{key}` | {ft['dtype']} | {tuple(ft['shape'])} | {FEATURE_DESCRIPTIONS.get(key, '')} |"
        )
    rows.append(
        "| `timestamp`, `frame_index`, `episode_index`, `index`, `task_index` | | | LeRobot bookkeeping |"
    )
    return "\n".join(rows)
