"""The paper's policy (``--policy.type=lhi``): CNN / CNN² extractors, insertion + recovery sub-modules,
two-stage training through lerobot-train and Algorithm 3 at inference.

Stage 1 (extractor + insertion module, manual set)::

    lerobot-train --policy.type=lhi --policy.stage=insertion --policy.extractor=cnn2 \\
        --dataset.repo_id=local/manual --dataset.root=DATA/manual --dataset.video_backend=pyav \\
        --policy.device=cpu --policy.push_to_hub=false --batch_size=32 --steps=1000 --output_dir=OUT/s1
    # or: lerobot-train --config_path=policies/stage1_cnn2.json --dataset.root=DATA/manual --output_dir=OUT/s1

Stage 2 (frozen extractor + insertion; recovery module, classifier, step predictor; LHI set)::

    lerobot-train --policy.path=OUT/s1/checkpoints/last/pretrained_model --policy.stage=recovery \\
        --policy.classifier=lstm --policy.lstm_window=5 --dataset.repo_id=local/lhi --dataset.root=DATA/lhi ...
    # or: lerobot-train --config_path=policies/stage2_cnn2_lstm5.json \\
    #         --policy.pretrained_path=OUT/s1/checkpoints/last/pretrained_model --dataset.root=DATA/lhi ...

Model selection (smallest validation loss over the saved checkpoints; writes OUT/s2/selected.json)::

    lerobot-lhi validate --run_dir=OUT/s2 --dataset_root=DATA/lhi \\
        --dataset_repo_id=local/lhi --episodes='[90,91,92]'

Evaluation (Algorithm 3; c_th from the CLI)::

    lerobot-eval --policy.path=OUT/s2/checkpoints/last/pretrained_model --policy.recovery_threshold=0.7 \\
        --env.type=wire_insertion --eval.n_episodes=36 --eval.batch_size=1 --policy.device=cpu
"""

from .configuration_lhi import LHIConfig

__all__ = ["LHIConfig"]
