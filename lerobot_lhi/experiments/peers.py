"""LeRobot's own policies as the reproduction's peers: ACT and Diffusion sized for 128² stereo on a CPU.

Their configurations are ``policies/peer_act.json`` and ``policies/peer_diffusion.json`` (partial lerobot-train
configs, like ours); what depends on the run is filled in here: the cameras they read, Diffusion's crop (from the
image size) and the schedule's warm-up (from the run's steps).
"""

from __future__ import annotations

import json

from lerobot_lhi.contract import CAMERAS, IMAGE_PREFIX, STATE
from lerobot_lhi.experiments.plan import warmup_steps
from lerobot_lhi.shipped import shipped_dir

LEROBOT_DEFAULT_STEPS = 100_000  # lerobot-train's default --steps
PEERS = ("act", "diffusion")
# what a peer's JSON gives a run
TRAINING_KEYS = ("use_policy_training_preset", "optimizer", "scheduler", "policy")


def peer_policy_args(peer: str, image_size: int, steps: int = LEROBOT_DEFAULT_STEPS) -> list[str]:
    """lerobot-train flags of a peer for a run of ``steps`` steps at ``image_size`` per eye; no pretrained weights
    (nothing downloads).

    Both read what our lab models read, the two eyes, plus the gripper position as LeRobot's robot state (Diffusion
    requires one): not the no-wire cameras (only Table 4's room models read those) and not the dataset's label columns,
    which LeRobot would otherwise take for inputs. Their learning rates are raised to 1e-4 (ACT's default 1e-5 is for
    long runs at its own data scale; our runs are a few hundred steps). Both follow the schedule every model trains
    under (``plan.WARMUP_FRACTION``): ACT's preset has none, so its own optimizer (AdamW, weight decay 1e-4, LeRobot's
    gradient clip) is given with LeRobot's ``cosine_annealing_with_warmup``; Diffusion keeps its preset's cosine
    (diffusers': the same curve) with the common warm-up.
    """
    if peer not in PEERS:
        raise ValueError(f"unknown peer policy {peer!r}: expected one of {PEERS}")
    saved = json.loads((shipped_dir("policies") / f"peer_{peer}.json").read_text())
    # the pipeline sets the data, budget and seed
    cfg = {k: v for k, v in saved.items() if k in TRAINING_KEYS}
    warmup = warmup_steps(steps)
    if peer == "act":
        cfg["scheduler"]["num_warmup_steps"] = warmup
    else:
        crop = max(8, image_size - image_size // 8)
        cfg["policy"].update(crop_shape=[crop, crop], scheduler_warmup_steps=warmup)
    inputs = {
        f"{IMAGE_PREFIX}{cam}": {"type": "VISUAL", "shape": [3, image_size, image_size]} for cam in CAMERAS
    }
    inputs[STATE] = {"type": "STATE", "shape": [3]}  # the env's agent_pos: the gripper position in mm
    return [*flags(cfg), f"--policy.input_features={json.dumps(inputs)}"]


def flags(cfg: dict, prefix: str = "--") -> list[str]:
    """A (partial) lerobot-train config as its command-line flags: ``{"policy": {"type": "act"}}`` ->
    ``--policy.type=act``; policy.type first, as draccus needs the choice before its fields."""
    out = []
    for key, value in sorted(cfg.items(), key=lambda kv: kv[0] != "type"):
        if isinstance(value, dict):
            out += flags(value, f"{prefix}{key}.")
        else:
            text = (
                "null"
                if value is None
                else str(value).lower()
                if isinstance(value, bool)
                else (json.dumps(value, separators=(",", ":")) if isinstance(value, list) else str(value))
            )
            out.append(f"{prefix}{key}={text}")
    return out
