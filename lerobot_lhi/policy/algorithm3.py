"""Algorithm 3 (docs/MODEL.md §5): the recovery trigger, the countdown and the LSTM's re-initialisation, as the
state one control step hands the next (as ACT keeps its action queue / temporal ensembler beside the network):

    o_ins, o_rec, o_label, o_step <- pi(L_t, R_t)
    o <- o_ins
    if o_label > c_th and k = 0:  k <- o_step
    if k > 0:  Initialize LSTM;  o <- o_rec;  k <- k - 1

with two optional [OURS] restrictions of the trigger (both off by default, i.e. the paper's rule): o_label > c_th
on ``trigger_min_frames`` consecutive frames, and none during the ``trigger_refractory_steps`` steps after a
recovery ends. Every tensor of the state has one row per env of the batch.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .configuration_lhi import LHIConfig


class Algorithm3:
    """Algorithm 3's state: k (recovery steps left), the trigger's counters and the LSTM classifier's frame history.

    ``step(model, f)`` is one control step from the current frame's features f (B, D): the action in the
    network's units (velocity / v_max) and the step's info (p, k, ...)."""

    def __init__(self, config: LHIConfig):
        self.config = config
        self.reset()

    def reset(self) -> None:
        """A new episode: k = 0, no trigger counted, an empty LSTM history."""
        self.k: Tensor | None = None
        self.run: Tensor | None = None  # consecutive frames with p > c_th outside recoveries
        self.cool: Tensor | None = None  # steps left in which no trigger may fire (after a recovery)
        self.hist: Tensor | None = None
        self.hist_valid: Tensor | None = None

    def ensure_state(self, f: Tensor) -> None:
        """Zero state for f's batch (B, D), unless the state already has B rows."""
        b = f.shape[0]
        if self.k is None or self.k.shape[0] != b:
            self.k = torch.zeros(b, dtype=torch.long, device=f.device)
            self.run = torch.zeros_like(self.k)
            self.cool = torch.zeros_like(self.k)
            self.hist = f.new_zeros(b, self.config.lstm_window, f.shape[1])
            self.hist_valid = torch.zeros(b, self.config.lstm_window, dtype=torch.bool, device=f.device)

    def classifier_prob(self, model, f: Tensor) -> Tensor:
        """The recovery classifier's p_t (B,); the LSTM's reads the history, which f joins first."""
        cfg = self.config
        if cfg.classifier == "frame":
            return torch.sigmoid(model.recovery_logit(f[:, None], None))
        self.hist = torch.roll(self.hist, -1, 1)
        self.hist[:, -1] = f
        self.hist_valid = torch.roll(self.hist_valid, -1, 1)
        self.hist_valid[:, -1] = True
        p = torch.sigmoid(model.recovery_logit(self.hist, self.hist_valid))
        if cfg.lstm_require_full_window:
            p = torch.where(self.hist_valid.all(1), p, torch.zeros_like(p))
        return p

    def step(self, model, f: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """One control step of ``model`` (:class:`~lerobot_lhi.policy.modeling_lhi.LHIModel`) on the features f."""
        cfg = self.config
        b = f.shape[0]
        self.ensure_state(f)
        o = model.insertion(f)  # o^t <- o^t_ins
        if cfg.submodules_enabled:
            p = self.classifier_prob(model, f)
            o_step = model.step_predictor(f)[:, 0] * cfg.recovery_steps_scale
            self.run = torch.where(p > cfg.recovery_threshold, self.run + 1, 0)
            # if o_label > c_th and k = 0 (with the defaults: run >= 1 iff p > c_th, and no cool-down)
            trigger = (self.run >= cfg.trigger_min_frames) & (self.k == 0) & (self.cool == 0)
            k_new = torch.clamp(torch.round(o_step), min=cfg.min_recovery_steps).long()
            self.k = torch.where(trigger, k_new, self.k)  # k <- o_step
            k_at_decision = self.k.clone()
            rec = self.k > 0  # if k > 0
            self.hist_valid[rec] = False  # Initialize LSTM (zero state, empty window)
            o = torch.where(rec.unsqueeze(-1), model.recovery(f), o)  # o^t <- o^t_rec
            self.k = self.k - rec.long()  # k <- k - 1
            self.run = torch.where(rec, 0, self.run)  # a run of frames above c_th starts after the recovery
            ended = rec & (self.k == 0)
            self.cool = torch.where(
                ended, cfg.trigger_refractory_steps, (self.cool - (~rec).long()).clamp(min=0)
            )
        else:
            p = torch.zeros(b, device=f.device)
            o_step = torch.zeros(b, device=f.device)
            trigger = rec = torch.zeros(b, dtype=torch.bool, device=f.device)
            k_at_decision = torch.zeros(b, dtype=torch.long, device=f.device)
        info = {
            "p": p,
            "k": k_at_decision,
            "k_left": self.k.clone(),
            "o_step": o_step,
            "triggered": trigger,
            "recovery": rec,
        }
        return o, info
