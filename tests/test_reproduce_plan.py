"""The pipeline's plan (what it runs, on which episodes) — the end-to-end run is tests/test_reproduce_micro.py."""

import pytest

from lerobot_lhi.experiments.reproduce import PRESETS, Pipeline, ReproduceConfig, peer_policy_args


def test_split_holds_out_the_last_episodes(tmp_path):
    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path))
    train, val, test = pipe.split(20, 0.1, 0.1)
    assert (train, val, test) == (list(range(16)), [16, 17], [18, 19])
    assert pipe.split(4, 0.1)[1] == [3]
    with pytest.raises(ValueError, match="2 episodes"):
        pipe.split(2, 0.1, 0.1)


def test_unknown_preset_is_named(tmp_path):
    with pytest.raises(ValueError, match="'huge'"):
        ReproduceConfig(preset="huge", output_dir=tmp_path)


def test_every_table_cell_is_evaluated_and_steps_are_unique(tmp_path):
    pipe = Pipeline(ReproduceConfig(preset="quick", output_dir=tmp_path))
    evals = pipe.evaluations()
    assert ("baseline", "curtain", None) in evals and ("proposed", "curtain", None) in evals
    for t in PRESETS["quick"].thresholds:
        assert ("proposed+sub", "curtain", t) in evals
    for light in ("sunny", "cloudy", "night"):
        assert ("proposed+ref+sub", light, 0.5) in evals and ("proposed+ref", light, None) in evals
        assert ("act", light, None) in evals and ("diffusion", light, None) in evals
    names = [n for n, _ in pipe.steps()]
    assert len(names) == len(set(names))
    # data flows one way: every training step comes after the recording it reads
    assert names.index("record_manual") < names.index("train_weak") < names.index("record_lhi") < names.index("train_proposed+sub")


def test_peer_args_never_download_weights():
    for peer in ("act", "diffusion"):
        assert "--policy.pretrained_backbone_weights=null" in peer_policy_args(peer, 64)
    with pytest.raises(ValueError, match="'pi0'"):
        peer_policy_args("pi0", 64)
