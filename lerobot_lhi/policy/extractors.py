"""Feature extractors E(x_L, x_R) -> f_t in R^feature_dim (docs/MODEL.md §2).

* :class:`BaselineCNN` - the paper's baseline ([15]-style): a standard 6-layer CNN on the stereo pair concatenated
  along channels ([OURS] layer widths).
* :class:`CNN2` - CNN² (Chen & Wu, NeurIPS 2019): dual feed-forward pathways (separate weights for the left and
  right eye), the parallax difference concatenated at every layer (``h~_L = h_L || (h_R - h_L)``), concentric
  multi-scale (CM) pooling before every conv, then a merged conv head.

Both take float images in [0, 1], shape (B, C, H, W) per eye, where C = 3 or 6 (current image, optionally
concatenated with the no-wire reference image, paper §4.6 / Fig. 16).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn


def cm_pool_reference(x: Tensor, scales: Sequence[int] = (1, 3, 5), stride: int = 1) -> Tensor:
    """Concentric multi-scale pooling (CNN² ``cmpooling``), written like the official code.

    For every scale s (processed in descending order), crop the map by ``(s_max - s) // 2`` on each border and
    max-pool with kernel s, the shared stride and no padding. All windows of one output pixel are centred on the
    same input pixel ``(i*stride + s_max//2, j*stride + s_max//2)``. The per-scale maps are concatenated along
    channels in the order [s_max, ..., s_min] (e.g. [5x5, 3x3, 1x1]): (B, C, H, W) -> (B, |S|*C, H', W') with
    ``H' = (H - s_max) // stride + 1``.
    """
    scales = sorted(scales, reverse=True)
    s_max = scales[0]
    h, w = x.shape[-2:]
    outs = []
    for s in scales:
        o = (s_max - s) // 2
        xs = x[..., o : h - o, o : w - o] if o > 0 else x
        outs.append(F.max_pool2d(xs, s, stride) if (s > 1 or stride > 1) else xs)
    return torch.cat(outs, dim=1)


def _running_max(x: Tensor, dim: int, scales: Sequence[int]) -> dict[int, Tensor]:
    """{s: m_s} with m_s[j] = max(x[j : j+s]) along ``dim`` (valid), for odd s, via m_{s+2}[j] = max(m_s[j], m_s[j+2])."""
    n = x.shape[dim]
    out = {1: x}
    if max(scales) >= 3:
        m = torch.maximum(
            torch.maximum(x.narrow(dim, 0, n - 2), x.narrow(dim, 1, n - 2)), x.narrow(dim, 2, n - 2)
        )
        out[3] = m
        for s in range(5, max(scales) + 1, 2):
            k = m.shape[dim]
            m = torch.maximum(m.narrow(dim, 0, k - 2), m.narrow(dim, 2, k - 2))
            out[s] = m
    return out


def cm_pool(x: Tensor, scales: Sequence[int] = (1, 3, 5), stride: int = 1) -> Tensor:
    """Concentric multi-scale pooling, same result as :func:`cm_pool_reference` (tested), computed with separable
    running maxima (elementwise ``torch.maximum`` of shifted views): ~2x faster CNN² forward on a CPU than
    ``max_pool2d`` (which computes indices here) when no gradient flows through the pooling."""
    scales = sorted(scales, reverse=True)
    if any(s % 2 == 0 for s in scales) or (x.requires_grad and torch.is_grad_enabled()):
        # max_pool2d's backward (indices) is cheaper than the chain of maximum backwards: use it when a gradient
        # must flow through the pooling (layers 2-3 in stage-1 training; layer 1 pools the raw images)
        return cm_pool_reference(x, scales, stride)
    s_max = scales[0]
    h, w = x.shape[-2:]
    ho, wo = (h - s_max) // stride + 1, (w - s_max) // stride + 1
    rows = _running_max(x, -1, scales)  # max over width windows
    outs = []
    for s in scales:
        o = (s_max - s) // 2
        r = rows[s][..., o : o + (wo - 1) * stride + 1 : stride]  # window starts for the concentric columns
        c = _running_max(r, -2, [s])[s]
        outs.append(c[..., o : o + (ho - 1) * stride + 1 : stride, :])
    return torch.cat(outs, dim=1)


def _dropped(x: Tensor, p: float, training: bool) -> Tensor:
    """Dropout on the last feature map, i.e. on the dense layer's input (CNN²'s authors use 0.5 there). Skipped
    at p = 0, so that a run without it draws nothing from the generator and stays bit-identical."""
    return F.dropout(x, p, training) if p > 0 else x


def _conv(
    cin: int, cout: int, k: int, stride: int = 1, padding: int | str = 0, bn: bool = False
) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride=stride, padding=padding, bias=not bn)]
    if bn:
        layers.append(nn.BatchNorm2d(cout))
    layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class DFPBlock(nn.Module):
    """One binocular layer of CNN²: parallax augmentation -> CM pooling -> conv (k x k, same, ReLU) per eye.

    ``diff=True`` is the paper form ``[h_L, h_R - h_L]`` / ``[h_R, h_L - h_R]``; ``diff=False`` is the official
    code's form for layers 2-3 (``[h_L, h_R]`` / ``[h_R, h_L]``). Weights are not shared between the eyes.
    """

    def __init__(
        self,
        cin: int,
        cout: int,
        kernel: int,
        stride: int,
        scales: Sequence[int] = (1, 3, 5),
        diff: bool = True,
        bn: bool = False,
    ):
        super().__init__()
        self.scales, self.stride, self.diff = tuple(scales), stride, diff
        c_pooled = 2 * cin * len(self.scales)
        self.conv_left = _conv(c_pooled, cout, kernel, padding="same", bn=bn)
        self.conv_right = _conv(c_pooled, cout, kernel, padding="same", bn=bn)

    def augment(self, h_l: Tensor, h_r: Tensor) -> tuple[Tensor, Tensor]:
        if self.diff:
            d = h_r - h_l
            return torch.cat([h_l, d], 1), torch.cat([h_r, -d], 1)
        return torch.cat([h_l, h_r], 1), torch.cat([h_r, h_l], 1)

    def forward(self, h_l: Tensor, h_r: Tensor) -> tuple[Tensor, Tensor]:
        a_l, a_r = self.augment(h_l, h_r)
        # pool both eyes in one call (the op is per channel), then the per-eye convs
        p = cm_pool(torch.cat([a_l, a_r], 0), self.scales, self.stride)
        p_l, p_r = p.chunk(2, 0)
        return self.conv_left(p_l), self.conv_right(p_r)


class CNN2(nn.Module):
    """CNN² feature extractor (docs/MODEL.md §2.1).

    3 DFP blocks (default 12/24/40 filters, k=5, CM strides 2/2/1, diff at every layer), merge by channel
    concatenation, a merged conv head (conv3 valid 128 -> 1x1 64 -> 1x1 16 = 6 conv layers in total),
    flatten and FC -> ReLU -> ``feature_dim``. ``batchnorm`` (BatchNorm after every conv) and ``dropout`` (on the
    dense layer's input) mean the same in both extractors, so that both networks get one setting; both are off by
    default, as published (``LHIConfig`` holds the setting the policy uses).
    """

    def __init__(
        self,
        in_channels: int = 3,
        image_size: tuple[int, int] = (64, 64),
        channels: Sequence[int] = (12, 24, 40),
        kernel: int = 5,
        strides: Sequence[int] = (2, 2, 1),
        head_channels: Sequence[int] = (128, 64, 16),
        scales: Sequence[int] = (1, 3, 5),
        diff_every_layer: bool = True,
        merge: str = "concat",
        batchnorm: bool = False,
        dropout: float = 0.0,
        feature_dim: int = 256,
        channels_last: bool = True,
    ):
        super().__init__()
        self.channels_last = channels_last
        self.dropout = dropout
        if merge not in ("concat", "add"):
            raise ValueError(f"merge must be 'concat' or 'add', got {merge!r}")
        self.merge = merge
        blocks, cin = [], in_channels
        for i, (c, s) in enumerate(zip(channels, strides, strict=True)):
            # the first block always subtracts (the official code does it at the input too)
            blocks.append(
                DFPBlock(cin, c, kernel, s, scales, diff=(i == 0) or diff_every_layer, bn=batchnorm)
            )
            cin = c
        self.blocks = nn.ModuleList(blocks)
        hc = [cin * (2 if merge == "concat" else 1), *head_channels]
        head = [_conv(hc[0], hc[1], 3, bn=batchnorm)]  # conv3 valid
        head += [_conv(hc[i], hc[i + 1], 1, bn=batchnorm) for i in range(1, len(hc) - 1)]
        self.head = nn.Sequential(*head)
        with torch.no_grad():
            n_flat = self._trunk(
                torch.zeros(1, in_channels, *image_size), torch.zeros(1, in_channels, *image_size)
            ).numel()
        self.flat_dim = n_flat
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(n_flat, feature_dim), nn.ReLU(inplace=True))
        self.feature_dim = feature_dim

    def _trunk(self, x_l: Tensor, x_r: Tensor) -> Tensor:
        h_l, h_r = x_l, x_r
        for blk in self.blocks:
            h_l, h_r = blk(h_l, h_r)
        m = torch.cat([h_l, h_r], 1) if self.merge == "concat" else h_l + h_r
        return self.head(m)

    def trace_shapes(self, x_l: Tensor, x_r: Tensor) -> list[tuple[str, tuple[int, ...]]]:
        """Per-stage shapes of the left pathway (tested against docs/MODEL.md §2.1)."""
        out = [("input", tuple(x_l.shape[1:]))]
        h_l, h_r = x_l, x_r
        for i, blk in enumerate(self.blocks, 1):
            a_l, a_r = blk.augment(h_l, h_r)
            out.append((f"L{i} augment", tuple(a_l.shape[1:])))
            p_l = cm_pool(a_l, blk.scales, blk.stride)
            out.append((f"L{i} cm-pool", tuple(p_l.shape[1:])))
            h_l, h_r = blk(h_l, h_r)
            out.append((f"L{i} conv", tuple(h_l.shape[1:])))
        m = torch.cat([h_l, h_r], 1) if self.merge == "concat" else h_l + h_r
        out.append(("merge", tuple(m.shape[1:])))
        for j, layer in enumerate(self.head):
            m = layer(m)
            out.append((f"head{j}", tuple(m.shape[1:])))
        out.append(("flatten", (m[0].numel(),)))
        return out

    def forward(self, x_l: Tensor, x_r: Tensor) -> Tensor:
        if self.channels_last:  # NHWC: ~1.3x faster convs and ~5x faster max-pooling on a CPU (same values)
            x_l = x_l.contiguous(memory_format=torch.channels_last)
            x_r = x_r.contiguous(memory_format=torch.channels_last)
        return self.fc(_dropped(self._trunk(x_l, x_r), self.dropout, self.training))


class BaselineCNN(nn.Module):
    """The baseline: a standard 6-layer CNN on ``concat(x_L, x_R)`` ([OURS] widths, docs/MODEL.md §2.2).

    c32 k5 s2 -> c32 k3 -> c64 k3 s2 -> c64 k3 -> c128 k3 s2 -> c128 k3 (BN with ``batchnorm``, ReLU each), then
    flatten (or global average pool) -> (dropout) -> FC -> ReLU -> ``feature_dim``.
    """

    def __init__(
        self,
        in_channels: int = 3,
        image_size: tuple[int, int] = (64, 64),
        channels: Sequence[int] = (32, 32, 64, 64, 128, 128),
        kernels: Sequence[int] = (5, 3, 3, 3, 3, 3),
        strides: Sequence[int] = (2, 1, 2, 1, 2, 1),
        batchnorm: bool = False,
        dropout: float = 0.0,
        pool: str = "flatten",
        feature_dim: int = 256,
        channels_last: bool = True,
    ):
        super().__init__()
        self.channels_last = channels_last
        self.dropout = dropout
        if pool not in ("flatten", "gap"):
            raise ValueError(f"pool must be 'flatten' or 'gap', got {pool!r}")
        layers, cin = [], 2 * in_channels
        for c, k, s in zip(channels, kernels, strides, strict=True):
            layers.append(_conv(cin, c, k, stride=s, padding=k // 2, bn=batchnorm))
            cin = c
        if pool == "gap":
            layers.append(nn.AdaptiveAvgPool2d(1))
        self.convs = nn.Sequential(*layers)
        with torch.no_grad():
            n_flat = self.convs(torch.zeros(1, 2 * in_channels, *image_size)).numel()
        self.flat_dim = n_flat
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(n_flat, feature_dim), nn.ReLU(inplace=True))
        self.feature_dim = feature_dim

    def forward(self, x_l: Tensor, x_r: Tensor) -> Tensor:
        x = torch.cat([x_l, x_r], 1)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.fc(_dropped(self.convs(x), self.dropout, self.training))
