"""Heads on top of the shared feature f_t (docs/MODEL.md §3; sizes are [OURS]).

* insertion / recovery modules: MLP feature_dim -> hidden -> ReLU -> 3 (velocity normalised by v_max)
* recovery classifier, baseline: MLP on the current frame's feature -> 1 logit
* recovery classifier, proposed: LSTM over the features of the last T frames -> last hidden -> FC -> 1 logit
* recovery-step predictor: MLP -> softplus -> k / k_scale (>= 0)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn


class MLPHead(nn.Module):
    def __init__(self, in_dim: int, hidden: int, out_dim: int, out_act: str | None = None):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_dim))
        self.out_act = out_act

    def forward(self, f: Tensor) -> Tensor:
        y = self.net(f)
        if self.out_act == "softplus":
            y = F.softplus(y)
        return y


class LSTMClassifier(nn.Module):
    """LSTM (1 layer) over a window of features -> logit of P(recovery | history).

    ``forward(seq, valid)``: ``seq`` (B, T, D) oldest first, ``valid`` (B, T) bool. Invalid frames must form a
    prefix of the window (episode start, or frames before the end of a recovery segment / an LSTM re-initialisation);
    the state stays at its zero initialisation through them, so a window with v valid frames gives exactly the
    output of a fresh LSTM run over those v frames (what the runtime loop sees after "Initialize LSTM").
    """

    def __init__(self, in_dim: int, hidden: int = 128):
        super().__init__()
        self.hidden = hidden
        self.cell = nn.LSTMCell(in_dim, hidden)
        self.out = nn.Linear(hidden, 1)

    def forward(self, seq: Tensor, valid: Tensor | None = None) -> Tensor:
        b, t, _ = seq.shape
        h = seq.new_zeros(b, self.hidden)
        c = seq.new_zeros(b, self.hidden)
        # one input projection for the whole window (cheaper than T separate matmuls)
        gx = F.linear(seq, self.cell.weight_ih, self.cell.bias_ih)  # (B, T, 4H)
        for i in range(t):
            g = gx[:, i] + F.linear(h, self.cell.weight_hh, self.cell.bias_hh)
            ig, fg, gg, og = g.chunk(4, 1)
            c_new = torch.sigmoid(fg) * c + torch.sigmoid(ig) * torch.tanh(gg)
            h_new = torch.sigmoid(og) * torch.tanh(c_new)
            if valid is None:
                h, c = h_new, c_new
            else:
                m = valid[:, i : i + 1].to(seq.dtype)
                h = m * h_new + (1 - m) * h
                c = m * c_new + (1 - m) * c
        return self.out(h).squeeze(-1)


def window_valid_mask(not_pad: Tensor, labels: Tensor | None) -> Tensor:
    """Validity of the frames of T-frame windows ending at the last position.

    ``not_pad`` (B, T) bool: the frame is inside the window's episode. ``labels`` (B, T) intervention labels c.
    A window must never reach back across the end of a recovery segment: if frame m is the last frame of a segment
    (c_m = 1, c_{m+1} = 0, both in the window), frames 0..m are masked (at runtime the LSTM was re-initialised
    during that recovery). Episode padding (a prefix) is masked too. The result is a suffix of True values.
    """
    valid = not_pad.bool()
    if labels is not None and labels.shape[1] > 1:
        y = (labels > 0.5) & valid
        end = y[:, :-1] & ~y[:, 1:]  # (B, T-1): a segment ends at m (m+1 is inside the window)
        end = torch.cat([end, torch.zeros_like(end[:, :1])], 1)
        # mask position j if a segment end occurs at some m >= j
        crossed = torch.flip(torch.cumsum(torch.flip(end.int(), [1]), 1), [1]) > 0
        valid = valid & ~crossed
    # padding can only be a prefix, but make the suffix property explicit (a masked frame masks all older ones)
    valid = torch.flip(torch.cumprod(torch.flip(valid.int(), [1]), 1), [1]).bool()
    return valid
