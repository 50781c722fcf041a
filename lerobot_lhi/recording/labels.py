"""Recovery-step labels from the per-frame intervention sequence (paper Algorithm 2, line 23).

Definition used (exact): an *intervention segment* is a maximal run of consecutive frames of one episode with
``c_t = 1``. For a segment of ``n`` frames starting at frame ``s``, frame ``s + k`` (``k = 0 … n-1``) gets

    recovery_steps[s + k] = n - k            (steps remaining in the segment, the current one included)

so the first frame of a segment carries ``n`` (the whole recovery's length), its last frame carries ``1``, and
every frame with ``c_t = 0`` carries ``0``. Segments never span two episodes (labels are computed per episode).
A recovery-step predictor trained on this target answers "how many more recovery steps before handing back to
the insertion module" (the autonomous loop of Algorithm 3 counts down the predicted number).
"""

from __future__ import annotations

import numpy as np


def intervention_segments(labels) -> list[tuple[int, int]]:
    """Half-open ``[start, end)`` index ranges of the maximal runs of truthy ``labels``."""
    c = np.asarray(labels).reshape(-1).astype(bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], c.astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def recovery_steps(labels) -> np.ndarray:
    """Per-frame steps remaining in the current intervention segment (see the module docstring), float32 (T,)."""
    c = np.asarray(labels).reshape(-1).astype(bool)
    out = np.zeros(c.shape[0], dtype=np.float32)
    for start, end in intervention_segments(c):
        out[start:end] = np.arange(end - start, 0, -1, dtype=np.float32)
    return out


def recovery_steps_per_episode(labels, episode_index) -> np.ndarray:
    """:func:`recovery_steps` over a flat multi-episode sequence, restarting at every episode boundary."""
    c = np.asarray(labels).reshape(-1)
    ep = np.asarray(episode_index).reshape(-1)
    if c.shape != ep.shape:
        raise ValueError(f"labels {c.shape} and episode_index {ep.shape} differ in length")
    out = np.zeros(c.shape[0], dtype=np.float32)
    bounds = np.flatnonzero(np.diff(ep)) + 1
    for a, b in zip(np.r_[0, bounds], np.r_[bounds, len(ep)], strict=True):
        out[a:b] = recovery_steps(c[a:b])
    return out
