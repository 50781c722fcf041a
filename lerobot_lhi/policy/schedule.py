"""The learning-rate schedule of our policy: LeRobot's linear warm-up + cosine decay to zero, with its horizon kept.

LeRobot's ``cosine_annealing_with_warmup`` decays to zero at the run's ``--steps``. A run stopped early and resumed
(the reproduction keeps the CNN² run's first epoch as the weak model that way) would then decay to zero at the stop,
and its resumed half would follow another curve than the unbroken run. ``num_decay_steps`` pins the step at which
the rate reaches zero; unset, it is the run's ``--steps`` and the schedule is LeRobot's exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.optim.schedulers import CosineAnnealingWithWarmupSchedulerConfig, LRSchedulerConfig


@LRSchedulerConfig.register_subclass("lhi_cosine")
@dataclass
class CosineToZeroSchedulerConfig(CosineAnnealingWithWarmupSchedulerConfig):
    num_warmup_steps: int = 0
    num_decay_steps: int | None = None  # the step at which the rate reaches zero; None: the run's --steps

    def build(self, optimizer, num_training_steps: int):
        return super().build(optimizer, self.num_decay_steps or num_training_steps)
