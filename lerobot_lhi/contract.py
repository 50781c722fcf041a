"""The names and numbers every layer agrees on: the task, the env's interface, the cameras, the dataset's keys and
the failure reasons.

Plain constants and nothing but the standard library, so the scene, the operators, the recording, the policy, the
robots and the experiments can all import it without loading each other's dependencies. Change a value here and
every layer follows; the dataset schema built from these keys is in ``recording/features.py``.
"""

from __future__ import annotations

from enum import StrEnum

# --- the task and its gymnasium id
TASK = (
    "insert the wire into the screw terminal hole"  # the dataset's task string and the env's task description
)
GYM_PACKAGE = "lerobot_lhi"  # lerobot's EnvConfig builds the gym id as f"{package_name}/{task}"
GYM_TASK = "WireInsertion-v0"
GYM_ID = f"{GYM_PACKAGE}/{GYM_TASK}"

# --- control: the action is the tip velocity in mm/s, each component clipped to +-V_MAX_MM_S
V_MAX_MM_S = 20.0
CONTROL_HZ = 20
# the Cartesian interface of robots and teleoperators (LeRobot feature names): tip position in mm, velocity in mm/s
AXES = ("x", "y", "z")
POS_KEYS = tuple(f"{a}.pos" for a in AXES)
VEL_KEYS = tuple(f"{a}.vel" for a in AXES)
MAX_EPISODE_STEPS = 200  # 10 s at CONTROL_HZ: the registered TimeLimit, a truncation named Failure.TIMEOUT

# --- cameras: the stereo pair, and the no-wire reference pair (paper §4.6)
CAMERAS = ("left", "right")
REF_SUFFIX = "_ref"  # a camera's no-wire reference is the camera's name + REF_SUFFIX
REF_CAMERAS = tuple(c + REF_SUFFIX for c in CAMERAS)

# --- dataset / policy keys (LeRobot's names where LeRobot has one)
IMAGE_PREFIX = "observation.images."
STATE = "observation.state"
ACTION = "action"
EXECUTED_ACTION = "observation.executed_action"
POLICY_ACTION = "observation.policy_action"
NOISE_ANGLES = "observation.noise_angles"
INTERVENTION_LABEL = "observation.intervention"  # c_t as float32: the recovery classifier's label
RECOVERY_STEPS = "observation.recovery_steps"
INTERVENTION = "intervention"  # c_t as bool: the column LeRobot's DAgger tools write
REWARD = "next.reward"
DONE = "next.done"
SUCCESS = "next.success"
# the scene's conditions (paper §4.3-4.5 and §4.6; their ranges live in scene/world.py) and the room's lights, which
# "mixed" draws from and Table 4 reports
CONDITION_NAMES = ("lab", "room")
ROOM_LIGHTING = ("sunny", "cloudy", "night")
# the perturbation factors of the robustness suite and their levels: 0 = nominal, 1 = an ordinary day in a real lab,
# 3 = a deliberate stress; their ranges live in scene/perturbations.py
PERTURBATIONS = ("camera_pose", "lighting", "distractors", "appearance", "image_corruption")
PERTURBATION_LEVELS = (0, 1, 2, 3)

# per-frame label / bookkeeping columns, named observation.* so they survive lerobot-train's preprocessor; a policy
# must not treat them as inputs
LABEL_KEYS = (EXECUTED_ACTION, POLICY_ACTION, NOISE_ANGLES, INTERVENTION_LABEL, RECOVERY_STEPS)


class Failure(StrEnum):
    """Why an episode did not succeed (``info["failure"]``). Members are strings: they compare equal to their
    values and serialise to them in JSON."""

    OUTSIDE_HOLE = "outside_hole"  # pattern 1: the tip missed the hole
    WIRE_BENT = "wire_bent"  # pattern 2: the wire bent on the face
    NOT_INSERTED = "not_inserted"  # reached the end past the face, but the tip is not in the chamber
    TIMEOUT = "timeout"  # the TimeLimit (MAX_EPISODE_STEPS unless max_episode_steps says otherwise) ran out
    PENETRATION = "penetration"  # guard: the wire went through solid geometry
    UNSTABLE = "unstable"  # guard: the simulation diverged
