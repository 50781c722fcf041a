"""The scene's privileged oracle behind LeRobot's ``Teleoperator`` interface.

It reads the true scene state of a connected ``lhi_sim_wire`` robot (never available to a policy) and gives
its command ``v_t`` as ``{x,y,z}.vel`` in mm/s; in watch mode its intervention button is reported as
``TeleopEvents.IS_INTERVENTION``. So LeRobot's own loops (lerobot-rollout's DAgger strategy, lerobot-record)
and ``lerobot-lhi record --robot.type=lhi_sim_wire`` get a headless operator.
"""

from __future__ import annotations

from lerobot.teleoperators.teleoperator import Teleoperator
from lerobot.teleoperators.utils import TeleopEvents

from lerobot_lhi.operators.oracle import OracleOperator
from lerobot_lhi.robots.cartesian import VEL_KEYS, NoCalibration, cartesian_action_features
from lerobot_lhi.robots.teleoperators.config_sim_oracle import LHISimOracleConfig


class LHISimOracle(NoCalibration, Teleoperator):
    config_class = LHISimOracleConfig
    name = "lhi_sim_oracle"

    def __init__(self, config: LHISimOracleConfig):
        super().__init__(config)
        self.config = config
        self.oracle = OracleOperator(watch=config.watch, human_like=config.human_like)
        self.robot = None
        self._connected = False
        self._episode = None

    @property
    def action_features(self) -> dict:
        return cartesian_action_features()

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        """Connects lazily: the robot it watches is looked up at the first action, since LeRobot's commands connect
        the teleoperator before the robot (lerobot-teleoperate, lerobot-record)."""
        self._connected = True

    def _watched(self):
        from lerobot_lhi.robots.sim_wire import connected_sim_robot

        if not self._connected:
            raise RuntimeError(f"{self} is not connected")
        if self.robot is None or not self.robot.is_connected:
            self.robot = connected_sim_robot(self.config.robot_id)
            self._episode = None
        return self.robot

    def _follow_episode(self) -> None:
        if self.robot.episode != self._episode:  # a new scene: the oracle starts over with its seed
            self._episode = self.robot.episode
            self.oracle.reset(self.robot.seed)

    def get_action(self) -> dict:
        self._watched()
        self._follow_episode()
        cmd = self.oracle.act(None, self.robot.scene_state())
        return dict(zip(VEL_KEYS, (float(x) for x in cmd.velocity), strict=True))

    def get_teleop_events(self) -> dict:
        """The button as LeRobot's event (the state of the latest ``get_action``)."""
        return {
            TeleopEvents.IS_INTERVENTION: bool(self.oracle.pressed),
            TeleopEvents.TERMINATE_EPISODE: False,
            TeleopEvents.SUCCESS: False,
            TeleopEvents.RERECORD_EPISODE: False,
        }

    def send_feedback(self, feedback: dict) -> None:
        pass

    def disconnect(self) -> None:
        self.robot = None
        self._connected = False
