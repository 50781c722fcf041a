"""What every operator (scripted oracle, a person through a LeRobot teleoperator) hands the recorder."""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OperatorCommand:
    """One control tick of an operator.

    velocity: the operator's tip-velocity command v_t in mm/s, shape (3,), float32 (the master robot's output).
    intervention: the master robot's button b_t (Algorithm 2); ignored in manual mode.
    """

    velocity: np.ndarray
    intervention: bool = False
