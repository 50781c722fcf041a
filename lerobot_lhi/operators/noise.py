"""Triangular rotation noise for manual recording (paper §3.3, Figs. 7-8; docs/MODEL.md §6).

The operator's command ``v_t`` is executed as ``M(α_t, β_t) · v_t`` where ``M = R_z(α) · R_y(β)`` is a rotation
(``|M v| = |v|``, ``M(0, 0) = I``): α deflects the insertion direction (+x) sideways (yaw, towards ±y), β vertically
(pitch, towards ∓z). The stored label stays the clean ``v_t`` (DART / CIL convention: the operator's reaction is
learnt, never the drift).

Each angle is an independent *triangular* noise process (Codevilla et al. 2018's "spike" noiser, made symmetric)::

    idle:    every control step, an event starts with probability ``p_occurrence``
    start:   amplitude A ~ U(amplitude_min_deg, amplitude_max_deg) with a random sign,
             length L ~ U{length_min .. length_max} steps, τ = 0
    during:  angle(τ) = A · (1 − |2τ/L − 1|)        0 → A at τ = L/2 → 0 at τ = L
    end:     after τ = L, a refractory gap of ``refractory`` steps before the next start can be tried

So the three random quantities of the paper (amplitude, length, occurrence) are drawn per event, and whether an
episode carries noise at all is drawn once per episode with ``episode_probability``.

Defaults ([OURS], sized for the 20 Hz scene and ~40-step episodes; every field is configurable, ``enable=False``
switches the noise off so that ``M = I`` always):

===================  ========  =============================================================
field                default   meaning
===================  ========  =============================================================
enable               True      master switch (False: α = β = 0 everywhere)
episode_probability  0.5       probability that an episode is noisy (conditional imitation learning uses 0.2)
p_occurrence         0.06      per-step start probability while idle (≈ 1.2 events/s at 20 Hz)
amplitude_min_deg    5.0       |A| lower bound, degrees
amplitude_max_deg    20.0      |A| upper bound, degrees (a 20° peak over 12 steps at 10 mm/s drifts ≈ 1 mm
                               sideways: the hole is 1.8 mm, so drift is recoverable but visible)
length_min           6         event length lower bound, control steps (0.3 s at 20 Hz)
length_max           16        event length upper bound, control steps (0.8 s at 20 Hz)
refractory           6         idle steps after an event before the next may start
===================  ========  =============================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_lhi.errors import UserError, in_range


@dataclass
class NoiseConfig:
    """Parameters of the two triangular angle processes α (yaw) and β (pitch). See the module docstring."""

    # Master switch: false → α = β = 0, M = I everywhere.
    enable: bool = True
    # Probability that an episode carries noise at all (drawn once per episode).
    episode_probability: float = 0.5
    # Per-control-step probability that an event starts while idle.
    p_occurrence: float = 0.06
    # Event amplitude |A| ~ U(amplitude_min_deg, amplitude_max_deg), degrees, random sign: lower bound.
    amplitude_min_deg: float = 5.0
    # Upper bound of the event amplitude, degrees.
    amplitude_max_deg: float = 20.0
    # Event length L ~ U{length_min..length_max}, control steps (triangle 0 → A at L/2 → 0 at L): lower bound.
    length_min: int = 6
    # Upper bound of the event length, control steps.
    length_max: int = 16
    # Idle steps after an event before the next one may start.
    refractory: int = 6

    def __post_init__(self) -> None:
        in_range("--noise.episode_probability", self.episode_probability, 0.0, 1.0)
        in_range("--noise.p_occurrence", self.p_occurrence, 0.0, 1.0)
        in_range("--noise.amplitude_min_deg", self.amplitude_min_deg, 0.0, 89.9)
        in_range("--noise.amplitude_max_deg", self.amplitude_max_deg, 0.0, 89.9)
        if self.amplitude_min_deg > self.amplitude_max_deg:
            raise UserError(
                f"--noise.amplitude_min_deg={self.amplitude_min_deg} is above "
                f"--noise.amplitude_max_deg={self.amplitude_max_deg}",
                fix="swap them",
            )
        in_range("--noise.length_min", self.length_min, 1, integer=True)
        in_range("--noise.length_max", self.length_max, 1, integer=True)
        if self.length_min > self.length_max:
            raise UserError(
                f"--noise.length_min={self.length_min} is above --noise.length_max={self.length_max}",
                fix="swap them",
            )
        in_range("--noise.refractory", self.refractory, 0, integer=True)


class TriangularNoise:
    """One triangular angle process (radians). ``step()`` returns the angle for the current control step."""

    def __init__(self, config: NoiseConfig, rng: np.random.Generator, active: bool = True):
        self.config = config
        self.rng = rng
        self.active = active and config.enable
        self._amplitude = 0.0  # signed, rad
        self._length = 0
        self._tau = -1  # -1: idle
        self._gap = 0
        self.events = 0  # events started so far (for summaries / tests)

    def step(self) -> float:
        cfg = self.config
        if not self.active:
            return 0.0
        if self._tau < 0:  # idle
            if self._gap > 0:
                self._gap -= 1
                return 0.0
            if self.rng.random() >= cfg.p_occurrence:
                return 0.0
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            self._amplitude = sign * math.radians(
                self.rng.uniform(cfg.amplitude_min_deg, cfg.amplitude_max_deg)
            )
            self._length = int(self.rng.integers(cfg.length_min, cfg.length_max + 1))
            self._tau = 0
            self.events += 1
        angle = self._amplitude * (1.0 - abs(2.0 * self._tau / self._length - 1.0))
        self._tau += 1
        if self._tau > self._length:
            self._tau = -1
            self._gap = cfg.refractory
        return float(angle)


def rotation_matrix(alpha: float, beta: float) -> np.ndarray:
    """``M(α, β) = R_z(α) · R_y(β)`` (float64, 3×3, orthonormal, det +1)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    rz = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    return rz @ ry


class RotationNoise:
    """The pair (α_t, β_t) and the executed command ``M_t v_t`` for one episode.

    >>> noise = RotationNoise(NoiseConfig()); noise.reset(seed=0)
    >>> v_exec, (alpha, beta) = noise.apply(np.array([10.0, 0, 0], np.float32))
    """

    def __init__(self, config: NoiseConfig | None = None):
        self.config = config or NoiseConfig()
        self.reset(seed=None)

    def reset(self, seed: int | None | np.random.Generator = None) -> None:
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        cfg = self.config
        self.noisy_episode = bool(cfg.enable and rng.random() < cfg.episode_probability)
        # independent streams for α and β so that changing one process's parameters does not shift the other
        rng_a, rng_b = (np.random.default_rng(s) for s in rng.integers(0, 2**63 - 1, size=2))
        self.alpha = TriangularNoise(cfg, rng_a, active=self.noisy_episode)
        self.beta = TriangularNoise(cfg, rng_b, active=self.noisy_episode)

    def step(self) -> tuple[float, float]:
        """Advance both processes one control step; returns (α_t, β_t) in radians."""
        return self.alpha.step(), self.beta.step()

    def apply(self, velocity: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
        """Advance one step and rotate ``velocity``: returns (``M_t v_t`` as float32, (α_t, β_t))."""
        alpha, beta = self.step()
        v = np.asarray(velocity, dtype=np.float64)
        if alpha == 0.0 and beta == 0.0:
            return v.astype(np.float32), (alpha, beta)
        return (rotation_matrix(alpha, beta) @ v).astype(np.float32), (alpha, beta)
