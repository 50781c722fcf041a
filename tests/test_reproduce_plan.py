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


@pytest.mark.parametrize("preset", ["standard", "paper", "micro"])
def test_every_table_cell_is_evaluated_and_steps_are_unique(tmp_path, preset):
    pipe = Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path))
    evals = {(e.variant, e.condition, e.lighting, e.threshold, e.validation) for e in pipe.evaluations()}
    for v in ("baseline", "proposed", "proposed-mono"):
        assert (v, "lab", "curtain", None, False) in evals
    for v in ("baseline+sub", "proposed+sub"):
        assert (v, "lab", "curtain", "selected", False) in evals
        for t in PRESETS[preset].thresholds:  # the sweep runs on validation seeds only
            assert (v, "lab", "curtain", t, True) in evals and (v, "lab", "curtain", t, False) not in evals
    for light in ("sunny", "cloudy", "night"):  # Table 4 in the room
        assert ("proposed+ref+sub", "room", light, 0.5, False) in evals
        assert ("proposed+ref", "room", light, None, False) in evals and ("proposed", "room", light, None, False) in evals
    for peer in PRESETS[preset].peers:
        assert (peer, "lab", "curtain", None, False) in evals
    names = [n for n, _ in pipe.steps()]
    assert len(names) == len(set(names))
    # data flows one way: every training step comes after the recording it reads; the room records its own sets
    for cond in ("lab", "room"):
        assert names.index(f"record_manual_{cond}") < names.index(f"train_{'weak' if cond == 'lab' else 'room_weak'}")
        assert names.index(f"train_{'weak' if cond == 'lab' else 'room_weak'}") < names.index(f"record_lhi_{cond}")
    assert names.index("record_lhi_lab") < names.index("train_proposed+sub")
    assert names.index("record_lhi_room") < names.index("train_room_proposed+ref+sub")
    # a selected-threshold evaluation comes after its whole validation sweep
    keys = [e.key for e in pipe.evaluations()]
    assert max(keys.index(f"val_proposed+sub_curtain_{t}") for t in PRESETS[preset].thresholds) < keys.index(
        "proposed+sub_curtain_selected")


@pytest.mark.parametrize("preset", list(PRESETS))
def test_every_manual_set_model_gets_the_same_samples(preset):
    """The budget rule, applied identically: ours and the peers see the same number of training samples."""
    p = PRESETS[preset]
    ours = p.stage1_steps * p.batch_size
    for _ in p.peers:
        assert p.peer_steps * p.peer_batch_size >= ours > (p.peer_steps - 1) * p.peer_batch_size


def test_the_parallax_ablation_feeds_one_eye(tmp_path):
    from lerobot_lhi.experiments.reproduce import ABLATION

    assert "--policy.stereo=false" in ABLATION.policy_args() and ABLATION.extractor == "cnn2"


def test_peer_args_never_download_weights():
    for peer in ("act", "diffusion"):
        assert "--policy.pretrained_backbone_weights=null" in peer_policy_args(peer, 64)
    with pytest.raises(ValueError, match="'pi0'"):
        peer_policy_args("pi0", 64)


def test_quick_runs_the_lab_tables_only(tmp_path):
    pipe = Pipeline(ReproduceConfig(preset="quick", output_dir=tmp_path))
    evals = pipe.evaluations()
    assert {e.condition for e in evals} == {"lab"} and all(e.lighting == "curtain" for e in evals)
    assert {e.variant for e in evals} == {"baseline", "proposed", "baseline+sub", "proposed+sub"}
    assert all(e.validation for e in evals if isinstance(e.threshold, float))
    names = [n for n, _ in pipe.steps()]
    assert "record_manual_room" not in names and "record_lhi_lab" in names
