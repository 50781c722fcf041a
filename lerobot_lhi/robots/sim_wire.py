"""The bundled scene behind LeRobot's ``Robot`` interface, so the robot path (lerobot-lhi record with a robot,
lerobot-rollout, lerobot-record) runs and is tested without hardware.

Features follow LeRobot's naming, which lerobot-rollout keys on: observation ``x.pos, y.pos, z.pos`` (tip, mm, the
env's ``agent_pos``) and the cameras ``left, right[, left_ref, right_ref]`` (HWC uint8); action ``x.vel, y.vel,
z.vel`` (tip velocity, mm/s, clipped to ±20 mm/s by the env). ``send_action`` also takes a tip *position*
``{x,y,z}.pos`` and moves towards it for one control period, so LeRobot's smooth-move and return-to-initial-position
helpers work on this velocity-controlled robot.

A robot has no episodes; the sim does. ``auto_reset`` starts the next one (seed + 1) the moment one ends, and
:meth:`new_episode` starts one explicitly (``lerobot-lhi record`` does). ``last_outcome`` keeps how the previous
episode ended; :meth:`scene_state` gives the privileged state to the scripted oracle teleoperator.

Under LeRobot's ``lerobot-record`` (which tells a robot nothing of the recording; ``lerobot_compat`` reads its
loop's frame): a ``--dataset.fps`` other than the scene's 20 Hz is refused before the dataset is created, and one
sim episode is one dataset episode: each recorded episode starts a fresh sim episode (seeds ``seed``, ``seed + 1``,
...: replay episode k with ``--robot.seed=<seed + k>``), the sim episode's end ends LeRobot's episode on that frame
(its ``exit_early`` event, the right-arrow key's), and the reset period between two is skipped (the sim holds
still; it needs no hands to reset). docs/SIM_ROBOT.md says more.
"""

from __future__ import annotations

import logging
import sys
import weakref

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_lhi.contract import CAMERAS, CONTROL_HZ, REF_CAMERAS
from lerobot_lhi.errors import UserError
from lerobot_lhi.lerobot_compat.hooks import lerobot_record_config, lerobot_record_loop
from lerobot_lhi.robots.cartesian import (
    VEL_KEYS,
    NoCalibration,
    action_to_velocity,
    cartesian_action_features,
    cartesian_state_features,
)
from lerobot_lhi.robots.config_sim_wire import LHISimWireConfig

logger = logging.getLogger(__name__)

# connected sim robots by id: the oracle teleoperator finds the scene it watches here
_CONNECTED: weakref.WeakValueDictionary[str, LHISimWire] = weakref.WeakValueDictionary()


def connected_sim_robot(robot_id: str | None = None) -> LHISimWire:
    """The connected ``lhi_sim_wire`` with this id (the only one when ``robot_id`` is None)."""
    if robot_id is not None:
        if robot_id not in _CONNECTED:
            raise RuntimeError(
                f"no connected lhi_sim_wire robot with id {robot_id!r} (connected: {sorted(_CONNECTED)})"
            )
        return _CONNECTED[robot_id]
    robots = list(_CONNECTED.values())
    if len(robots) != 1:
        raise RuntimeError(
            f"{len(robots)} lhi_sim_wire robots are connected; name one with --teleop.robot_id"
        )
    return robots[0]


class LHISimWire(NoCalibration, Robot):
    config_class = LHISimWireConfig
    name = "lhi_sim_wire"

    def __init__(self, config: LHISimWireConfig):
        record = lerobot_record_config()  # made by lerobot-record: before it creates the dataset
        if record is not None and record.dataset.fps != CONTROL_HZ:
            err = UserError(
                "--dataset.fps",
                record.dataset.fps,
                f"{CONTROL_HZ}: lhi_sim_wire steps its scene at {CONTROL_HZ} Hz, one step per frame",
                fix=f"pass --dataset.fps={CONTROL_HZ} (nothing was written)",
            )
            # a usage error, as argparse ends one: LeRobot would wrap any exception raised here in a ValueError
            # that prints the whole robot config before this message
            print(f"lerobot-record: error: {err}", file=sys.stderr)
            raise SystemExit(2)
        super().__init__(config)
        self.config = config
        self.env = None
        self._obs: dict | None = None
        self.seed = config.seed - 1  # the first new_episode() uses config.seed
        self.episode = -1  # episodes started since connect (the oracle resets on a change)
        self.info: dict = {}
        self.done = False
        self.last_outcome: dict | None = None
        self._steps = 0  # steps of the current episode
        self._dataset_episode: float | None = None  # lerobot-record's episode the sim episode is recorded in

    @property
    def cameras_names(self) -> tuple[str, ...]:
        return CAMERAS + (REF_CAMERAS if self.config.env.reference_images else ())

    @property
    def cameras(self) -> dict:
        """The rendered cameras by name (LeRobot's commands size their image writers by ``len(robot.cameras)``)."""
        return dict.fromkeys(self.cameras_names)

    @property
    def observation_features(self) -> dict:
        img = (self.config.env.image_size, self.config.env.image_size, 3)
        return {**cartesian_state_features(), **{c: img for c in self.cameras_names}}

    @property
    def action_features(self) -> dict:
        return cartesian_action_features()

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    @property
    def control_hz(self) -> float:
        return float(CONTROL_HZ)

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise RuntimeError(f"{self} is already connected")
        self.env = self.config.env.make_env()  # as lerobot-eval makes it: its TimeLimit ends an episode
        _CONNECTED[str(self.id)] = self
        self.new_episode()

    def new_episode(self, seed: int | None = None) -> None:
        """Start an episode (``seed``, or the previous seed + 1)."""
        self._require_connected()
        self.seed = self.seed + 1 if seed is None else int(seed)
        self._obs, self.info = self.env.reset(seed=self.seed)
        self.episode += 1
        self.done = False
        self._steps = 0

    def scene_state(self):
        """Privileged scene state (for the scripted oracle teleoperator only, never for a policy)."""
        self._require_connected()
        return self.env.unwrapped.scene_state()

    def get_observation(self) -> dict:
        self._require_connected()
        loop = lerobot_record_loop()
        if loop is not None and loop[1] and loop[2] != self._dataset_episode:
            # lerobot-record starts a dataset episode: a fresh sim episode for it (the first one already is)
            self._dataset_episode = loop[2]
            if self._steps or self.done:
                self.new_episode()
        pos = self._obs["agent_pos"]
        obs = {k: float(v) for k, v in zip(cartesian_state_features(), pos, strict=True)}
        obs.update({c: self._obs["pixels"][c] for c in self.cameras_names})
        return obs

    def send_action(self, action: dict) -> dict:
        self._require_connected()
        loop = lerobot_record_loop()
        if (
            loop is not None and not loop[1]
        ):  # lerobot-record's reset period: nothing to reset by hand, end it
            loop[0]["exit_early"] = True
            return {k: 0.0 for k in VEL_KEYS}
        if self.done:  # an ended episode without auto_reset: hold still until new_episode()
            return {k: 0.0 for k in VEL_KEYS}
        v = action_to_velocity(action, self._obs["agent_pos"], self.control_hz)
        v = np.clip(v, self.env.action_space.low, self.env.action_space.high)
        self._obs, _, terminated, truncated, self.info = self.env.step(v)
        self._steps += 1
        if terminated or truncated:
            self.last_outcome = {
                "seed": self.seed,
                "success": bool(self.info["is_success"]),
                "failure": self.info.get("failure"),
                "steps": self.env.unwrapped.world.n_steps,
            }
            self.done = True
            if (
                loop is not None
            ):  # lerobot-record: its episode ends with this frame, the next starts a new one
                loop[0]["exit_early"] = True
            elif self.config.auto_reset:
                logger.info(
                    "lhi_sim_wire episode %d ended (%s); starting the next", self.episode, self.last_outcome
                )
                self.new_episode()
        return dict(zip(VEL_KEYS, (float(x) for x in v), strict=True))

    def disconnect(self) -> None:
        if self.env is None:
            return
        self.env.close()
        self.env = None
        _CONNECTED.pop(str(self.id), None)

    def _require_connected(self) -> None:
        if self.env is None:
            raise RuntimeError(f"{self} is not connected; call connect() first")
