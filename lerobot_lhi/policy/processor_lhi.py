"""Pre/post-processors of the LHI policy (lerobot's defaults: rename, batch dim, device, (un)normalise).

The normalisation mapping is IDENTITY for every feature (LHIConfig): pixels arrive in [0, 1] and actions in mm/s;
the model scales them with fixed constants, so stage-1 and stage-2 datasets with different statistics cannot
silently change the meaning of a frozen module's output. Label columns are named ``observation.*`` (docs/DESIGN.md),
so the stock ``batch_to_transition`` keeps them in fresh, ``--policy.path`` and ``--resume`` runs alike: no custom
converter is needed and the saved processor JSON loads with plain LeRobot.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_lhi import LHIConfig


def make_lhi_pre_post_processors(
    config: LHIConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
