"""Algorithm 1 (manual mode): the operator inserts; a rotation ``M_t`` from triangular noise deflects the command.

Per control step t (paper Alg. 1 lines 7-14): get the stereo pair (the source's observation), the operator's
command ``v_t``, the noise angles (α_t, β_t) → ``M_t``; execute ``ṽ_t = M_t v_t`` (clipped to the action box);
store the frame with the clean label ``action = v_t``, plus ``observation.executed_action = ṽ_t`` and
``observation.noise_angles = (α_t, β_t)``. The start ``p_home + p_noise`` is drawn by the source's episode start
(the env's ``reset(seed)``, the robot's ``new_episode(seed)``); the episode ends when the source says so.
"""

from __future__ import annotations

import numpy as np

from lerobot_lhi.operators.noise import RotationNoise
from lerobot_lhi.recording.episode import derive_seed


class Manual:
    """Algorithm 1's tick (:func:`~lerobot_lhi.recording.episode.record_episode` runs it): the noise rotates the
    operator's command; the clean command is the label, the button means nothing."""

    button = False  # whether the operator's intervention button means anything in this mode

    def __init__(self, cfg):
        """``cfg``: a :class:`~lerobot_lhi.recording.record.RecordConfig` (its ``noise``)."""
        self.noise = RotationNoise(cfg.noise)

    @staticmethod
    def oracle(cfg):
        """The scripted operator of this mode: the scene's oracle inserting (``--oracle_human_like``)."""
        from lerobot_lhi.operators.oracle import OracleOperator

        return OracleOperator(human_like=cfg.oracle_human_like)

    def load(self, source) -> None:
        """Nothing to load for ``source`` (LHI loads its weak model here)."""

    def reset(self, seed: int) -> None:
        self.noise.reset(derive_seed(seed, 1))

    def drive(self, clip, obs, v: np.ndarray, button: bool):
        v_rot, angles = self.noise.apply(v)  # ṽ_t = M_t v_t
        return clip(v_rot), np.zeros(3), angles, False

    def finish(self, result, labels, recorder) -> None:
        """The episode's noise into its result; recovery_steps stay 0 (no interventions in manual mode)."""
        result.noisy = self.noise.noisy_episode
        result.noise_events = self.noise.alpha.events + self.noise.beta.events
