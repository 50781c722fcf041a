"""A tiny, untrained LeRobot ACT checkpoint as the weak model of an LHI recording, for the tests and benchmarks
(production code has no use for an untrained model: a real recording loads a trained one with --policy.path)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_lhi.contract import ACTION, CAMERAS, IMAGE_PREFIX, STATE


def save_untrained_act(
    path: str | Path,
    image_size: int,
    camera_names: tuple[str, ...] = CAMERAS,
    stats: dict | None = None,
    seed: int = 0,
    chunk_size: int = 10,
) -> Path:
    """Save a tiny, untrained LeRobot ACT checkpoint (config, weights, pre/post-processors) usable as a weak model.

    With ``stats`` from a manual set (``LeRobotDatasetMetadata.stats``) its actions come out near the dataset's mean
    command (a roughly straight, unaimed push), so the oracle has failures to recover from. No download: the
    ResNet-18 backbone is randomly initialised.
    """
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    torch.manual_seed(seed)
    inputs = {
        IMAGE_PREFIX + c: PolicyFeature(type=FeatureType.VISUAL, shape=(3, image_size, image_size))
        for c in camera_names
    }
    inputs[STATE] = PolicyFeature(type=FeatureType.STATE, shape=(3,))
    cfg = ACTConfig(
        input_features=inputs,
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(3,))},
        pretrained_backbone_weights=None,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        use_vae=False,
        chunk_size=chunk_size,
        n_action_steps=chunk_size,
        device="cpu",
        push_to_hub=False,
    )
    policy = ACTPolicy(cfg)
    if stats is not None:
        stats = {
            k: {s: np.asarray(v) for s, v in st.items()}
            for k, st in stats.items()
            if k in inputs or k == ACTION
        }
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    path = Path(path)
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path
