"""Unit tests of the LHI policy: blocks vs docs/MODEL.md, CM pooling, parallax path, stage-2 freeze, Algorithm 3,
round trip, missing-key errors."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_lhi.policy.configuration_lhi import LEFT, LEFT_REF, RIGHT, RIGHT_REF, LHIConfig
from lerobot_lhi.policy.extractors import CNN2, BaselineCNN, cm_pool, cm_pool_reference
from lerobot_lhi.policy.heads import LSTMClassifier, window_valid_mask
from lerobot_lhi.policy.modeling_lhi import LHIPolicy

sys.path.insert(0, str(Path(__file__).parent))
from policy_fixtures import make_dataset  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _hermetic(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


def make_config(size=64, refs=False, **kw) -> LHIConfig:
    img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size))
    inputs = {LEFT: img, RIGHT: img, "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(3,))}
    if refs:
        inputs |= {LEFT_REF: img, RIGHT_REF: img}
    return LHIConfig(
        input_features=inputs,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))},
        device="cpu",
        use_reference_images=refs,
        **kw,
    )


def obs(b=1, size=64, refs=False, seed=0):
    g = torch.Generator().manual_seed(seed)
    keys = [LEFT, RIGHT] + ([LEFT_REF, RIGHT_REF] if refs else [])
    return {k: torch.rand(b, 3, size, size, generator=g) for k in keys}


# ---------------------------------------------------------------- docs/MODEL.md shapes
def test_cnn2_shapes_match_the_model_doc():
    net = CNN2(3, (128, 128))
    x = torch.rand(1, 3, 128, 128)
    shapes = dict(net.trace_shapes(x, x))
    expected = {
        "input": (3, 128, 128),
        "L1 augment": (6, 128, 128),
        "L1 cm-pool": (18, 62, 62),
        "L1 conv": (12, 62, 62),
        "L2 augment": (24, 62, 62),
        "L2 cm-pool": (72, 29, 29),
        "L2 conv": (24, 29, 29),
        "L3 augment": (48, 29, 29),
        "L3 cm-pool": (144, 25, 25),
        "L3 conv": (40, 25, 25),
        "merge": (80, 25, 25),
        "head0": (128, 23, 23),
        "head1": (64, 23, 23),
        "head2": (16, 23, 23),
        "flatten": (8464,),
    }
    assert shapes == expected
    per_path = sum(p.numel() for b in net.blocks for p in b.conv_left.parameters())
    assert per_path == 192_676  # docs/MODEL.md §2.1
    assert sum(p.numel() for p in net.head.parameters()) == 101_584
    assert net(x, x).shape == (1, 256)


def test_cnn2_64px_and_baseline_shapes():
    net = CNN2(3, (64, 64))
    assert net.flat_dim == 16 * 7 * 7  # 784 (docs/MODEL.md §2.1)
    base = BaselineCNN(3, (128, 128))
    # docs/MODEL.md §2.2: 290,496 conv weights (+ 448 biases = 290,944 without BN); ours has BN instead of biases
    weights = sum(m.weight.numel() for m in base.convs.modules() if isinstance(m, torch.nn.Conv2d))
    assert weights + 448 == 290_944
    assert base.flat_dim == 128 * 16 * 16
    assert base(torch.rand(2, 3, 128, 128), torch.rand(2, 3, 128, 128)).shape == (2, 256)
    # with reference images each eye has 6 channels
    assert CNN2(6, (64, 64))(torch.rand(1, 6, 64, 64), torch.rand(1, 6, 64, 64)).shape == (1, 256)


# ---------------------------------------------------------------- CM pooling
def test_cm_pool_hand_made_tensor():
    x = torch.zeros(1, 1, 7, 7)
    x[0, 0, 3, 3] = 1.0  # centre
    x[0, 0, 1, 1] = 5.0  # inside the 5x5 window of centre (3,3), outside its 3x3
    x[0, 0, 2, 4] = 3.0  # inside the 3x3 window of (3,3)
    y = cm_pool(x, (1, 3, 5), stride=1)
    assert y.shape == (1, 3, 3, 3)  # (7 - 5)/1 + 1 = 3, channels [5x5, 3x3, 1x1]
    # output pixel (1,1) is centred on input (1+2, 1+2) = (3,3)
    assert y[0, 0, 1, 1] == 5.0 and y[0, 1, 1, 1] == 3.0 and y[0, 2, 1, 1] == 1.0
    # the 1x1 branch equals the input at the window centre
    assert torch.equal(y[0, 2], x[0, 0, 2:5, 2:5])
    # strided: output (i,j) centred on (2i+2, 2j+2); size floor((9-5)/2)+1 = 3
    z = torch.arange(81.0).view(1, 1, 9, 9)
    ys = cm_pool(z, (1, 3, 5), stride=2)
    assert ys.shape == (1, 3, 3, 3)
    assert torch.equal(ys[0, 2], z[0, 0, 2:7:2, 2:7:2])
    assert ys[0, 1, 0, 0] == z[0, 0, 1:4, 1:4].max() and ys[0, 0, 2, 2] == z[0, 0, 4:9, 4:9].max()


@pytest.mark.parametrize(
    "shape,stride", [((2, 4, 64, 64), 2), ((2, 4, 30, 30), 2), ((1, 3, 13, 13), 1), ((1, 2, 9, 10), 2)]
)
def test_cm_pool_fast_path_equals_reference(shape, stride):
    x = torch.randn(*shape)
    assert torch.equal(cm_pool(x, (1, 3, 5), stride), cm_pool_reference(x, (1, 3, 5), stride))
    assert torch.equal(cm_pool(x, (1, 3), stride), cm_pool_reference(x, (1, 3), stride))


def test_parallax_swap_changes_features_and_diff_flag():
    torch.manual_seed(0)
    net = CNN2(3, (64, 64)).eval()
    a, b = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    fa, fb = net(a, b), net(b, a)
    assert not torch.allclose(fa, fb)
    # the first block sees the difference image: identical eyes give a zero difference channel
    blk = net.blocks[0]
    al, ar = blk.augment(a, a)
    assert torch.count_nonzero(al[:, 3:]) == 0 and torch.count_nonzero(ar[:, 3:]) == 0
    al, ar = blk.augment(a, b)
    assert torch.allclose(al[:, 3:], b - a) and torch.allclose(ar[:, 3:], a - b)
    # code form (diff_every_layer=False) concatenates without subtraction from layer 2 on
    net2 = CNN2(3, (64, 64), diff_every_layer=False)
    assert net2.blocks[0].diff and not net2.blocks[1].diff


# ---------------------------------------------------------------- windows / LSTM
def test_window_mask_never_crosses_segment_end():
    not_pad = torch.tensor([[True] * 5, [False, False, True, True, True], [True] * 5])
    labels = torch.tensor([[0, 1, 1, 0, 0], [0, 0, 0, 1, 1], [1, 1, 1, 1, 1]]).float()
    v = window_valid_mask(not_pad, labels)
    assert v.tolist() == [[False, False, False, True, True], [False, False, True, True, True], [True] * 5]


def test_lstm_masked_prefix_equals_fresh_run():
    torch.manual_seed(0)
    lstm = LSTMClassifier(8, 16)
    seq = torch.randn(1, 5, 8)
    valid = torch.tensor([[False, False, True, True, True]])
    assert torch.allclose(lstm(seq, valid), lstm(seq[:, 2:]), atol=1e-6)
    ref = torch.nn.LSTM(8, 16, batch_first=True)
    ref.load_state_dict(
        {
            "weight_ih_l0": lstm.cell.weight_ih,
            "weight_hh_l0": lstm.cell.weight_hh,
            "bias_ih_l0": lstm.cell.bias_ih,
            "bias_hh_l0": lstm.cell.bias_hh,
        }
    )
    out, _ = ref(seq)
    assert torch.allclose(lstm.out(out[:, -1]).squeeze(-1), lstm(seq), atol=1e-6)


# ---------------------------------------------------------------- stage-2 freeze
@pytest.mark.parametrize("extractor", ["cnn", "cnn2"])
def test_stage2_freezes_extractor_and_insertion(extractor):
    torch.manual_seed(0)
    pol = LHIPolicy(make_config(stage="recovery", extractor=extractor, classifier="frame", pos_weight=2.0))
    pol.train()
    frozen = {
        k: v.clone()
        for k, v in pol.state_dict().items()
        if k.startswith(("model.extractor.", "model.insertion."))
    }
    rec0 = pol.model.recovery.net[0].weight.clone()
    opt = torch.optim.Adam(pol.get_optim_params(), lr=1e-2)
    for i in range(3):
        batch = obs(4, seed=i) | {
            "action": torch.randn(4, 3) * 10,
            "observation.intervention": torch.tensor([[1.0], [0.0], [1.0], [0.0]]),
            "observation.recovery_steps": torch.tensor([[3.0], [0.0], [2.0], [0.0]]),
        }
        loss, info = pol(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    for k, v in pol.state_dict().items():
        if k in frozen:
            assert torch.equal(v, frozen[k]), k  # includes BatchNorm running stats (kept in eval mode)
    assert not torch.equal(pol.model.recovery.net[0].weight, rec0)
    assert all(p.requires_grad is False for p in pol.model.extractor.parameters())
    assert {"bce", "rmse_rec", "rmse_k", "acc"} <= set(info)


# ---------------------------------------------------------------- Algorithm 3
class Scripted(torch.nn.Module):
    """Returns the next value of a script for every call (batch 1)."""

    def __init__(self, values, transform=lambda v: v):
        super().__init__()
        self.values, self.i, self.transform, self.calls = list(values), 0, transform, []

    def forward(self, *args):
        self.calls.append(args)
        v = self.values[min(self.i, len(self.values) - 1)]
        self.i += 1
        return torch.tensor([[self.transform(v)]])


class Const(torch.nn.Module):
    def __init__(self, v):
        super().__init__()
        self.v = v

    def forward(self, f):
        return torch.full((f.shape[0], 3), self.v)


def _logit(p):
    return float(torch.logit(torch.tensor(p)))


def test_algorithm3_frame_classifier_k_countdown_and_threshold():
    pol = LHIPolicy(make_config(stage="recovery", classifier="frame", recovery_threshold=0.7)).eval()
    pol.model.insertion, pol.model.recovery = Const(0.5), Const(-0.5)  # -> +10 / -10 mm/s
    probs = [0.1, 0.65, 0.9, 0.95, 0.99, 0.2, 0.8, 0.1]
    steps = [9.0, 9.0, 3.0, 7.0, 7.0, 7.0, 1.6, 9.0]
    pol.model.frame_classifier = Scripted([_logit(p) for p in probs])
    pol.model.step_predictor = Scripted([s / pol.config.recovery_steps_scale for s in steps])
    pol.model.step_predictor.forward = lambda f, s=pol.model.step_predictor: Scripted.forward(s, f)[:, :1]
    pol.reset()
    acts = [pol.select_action(obs())[0, 0].item() for _ in probs]
    # t0 p=.1 insert; t1 .65<.7 insert; t2 fires, k=3 -> rec x3 (t2,t3,t4; p>th ignored while k>0);
    # t5 p=.2 insert; t6 fires with round(1.6)=2 -> rec (t6,t7)
    assert acts == [10, 10, -10, -10, -10, 10, -10, -10]
    ks = [h["k"][0] for h in pol.step_history]
    assert ks == [0, 0, 3, 2, 1, 0, 2, 1]
    assert [h["k_left"][0] for h in pol.step_history] == [0, 0, 2, 1, 0, 0, 1, 0]
    assert pol.step_history[2]["triggered"] == [True] and pol.step_history[3]["triggered"] == [False]
    assert abs(pol.last_info["p"].item() - 0.1) < 1e-5
    pol.reset()
    assert pol.step_history == [] and pol.algorithm3.k is None


def _scripted_frame_policy(probs, k=2.0, **kw):
    """A one-frame-classifier policy whose classifier returns ``probs`` in turn and whose step predictor says k."""
    pol = LHIPolicy(make_config(stage="recovery", classifier="frame", recovery_threshold=0.5, **kw)).eval()
    pol.model.insertion, pol.model.recovery = Const(0.5), Const(-0.5)  # -> +10 / -10 mm/s
    pol.model.frame_classifier = Scripted([_logit(p) for p in probs])
    pol.model.step_predictor = Const(k / pol.config.recovery_steps_scale)
    pol.model.step_predictor.forward = lambda f: torch.full(
        (f.shape[0], 1), k / pol.config.recovery_steps_scale
    )
    pol.reset()
    return pol


HI, LO = 0.9, 0.1


@pytest.mark.parametrize(
    "min_frames, expected",
    [
        # the paper's rule: every frame above c_th with k = 0 fires (k = 2 steps of recovery each time)
        (1, [-10, -10, 10, -10, -10, -10, -10, -10, -10, -10, -10]),
        # three frames in a row: t0-t1 is a run of two (broken at t2); t3-t5 fires at t5; the run restarts after the
        # recovery (t7-t9) and fires at t9
        (3, [10, 10, 10, 10, 10, -10, -10, 10, 10, -10, -10]),
    ],
)
def test_algorithm3_trigger_min_frames(min_frames, expected):
    probs = [HI, HI, LO, HI, HI, HI, HI, HI, HI, HI, HI]
    pol = _scripted_frame_policy(probs, trigger_min_frames=min_frames)
    assert [pol.select_action(obs())[0, 0].item() for _ in probs] == expected
    fired = [t for t, h in enumerate(pol.step_history) if h["triggered"][0]]
    assert fired == ([0, 3, 5, 7, 9] if min_frames == 1 else [5, 9])


def test_algorithm3_trigger_refractory_after_recovery():
    probs = [HI] * 10
    pol = _scripted_frame_policy(probs, trigger_refractory_steps=3)
    acts = [pol.select_action(obs())[0, 0].item() for _ in probs]
    # fires at t0 (recovery t0-t1), none during t2-t4 although p > c_th, fires again at t5 (t5-t6), then t7-t9
    assert acts == [-10, -10, 10, 10, 10, -10, -10, 10, 10, 10]
    pol.reset()  # a new episode starts without a cool-down
    assert pol.select_action(obs())[0, 0].item() == -10


@pytest.mark.parametrize("field, value", [("trigger_min_frames", 0), ("trigger_refractory_steps", -1)])
def test_trigger_rule_bad_values_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        make_config(stage="recovery", **{field: value})


def test_algorithm3_lstm_reinitialised_during_recovery():
    cfg = make_config(stage="recovery", classifier="lstm", lstm_window=3, recovery_threshold=0.5)
    pol = LHIPolicy(cfg).eval()
    pol.model.insertion, pol.model.recovery = Const(0.5), Const(-0.5)
    clf = Scripted([_logit(p) for p in [0.1, 0.1, 0.9, 0.1, 0.1, 0.1, 0.1]])
    seen = []

    def fake_lstm(seq, valid):
        seen.append(valid.clone())
        return Scripted.forward(clf)[0]

    clf.forward = fake_lstm
    pol.model.lstm_classifier = clf
    pol.model.step_predictor = Const(2.0 / cfg.recovery_steps_scale)
    pol.model.step_predictor.forward = lambda f: torch.full((f.shape[0], 1), 2.0 / cfg.recovery_steps_scale)
    acts = [pol.select_action(obs(seed=t))[0, 0].item() for t in range(7)]
    assert acts == [10, 10, -10, -10, 10, 10, 10]
    n_valid = [int(v.sum()) for v in seen]
    # history grows 1,2,3; fires at t2 (k=2) -> cleared at t2 and t3; then grows again 1,2,3
    assert n_valid == [1, 2, 3, 1, 1, 2, 3]


def test_recovery_probability_keeps_history_without_acting():
    pol = LHIPolicy(make_config(stage="recovery", classifier="lstm", lstm_window=3)).eval()
    ps = [pol.recovery_probability(obs(seed=t)) for t in range(4)]
    assert (
        all(p.shape == (1,) for p in ps)
        and int(pol.algorithm3.hist_valid.sum()) == 3
        and pol.step_history == []
    )
    pol.reset()
    assert torch.allclose(pol.recovery_probability(obs(seed=0)), ps[0])


def test_stage1_checkpoint_runs_without_submodules():
    pol = LHIPolicy(make_config(stage="insertion")).eval()
    pol.model.frame_classifier = Scripted([10.0])
    pol.model.lstm_classifier = Scripted([10.0])
    a = pol.select_action(obs(2))
    assert a.shape == (2, 3) and pol.step_history[-1]["recovery"] == [False, False]
    assert torch.allclose(a, pol.predict_action_chunk(obs(2))[:, 0])


# ---------------------------------------------------------------- round trip
@pytest.mark.parametrize(
    "variant",
    [dict(extractor="cnn2", classifier="lstm", refs=True), dict(extractor="cnn", classifier="frame")],
)
def test_save_from_pretrained_round_trip(tmp_path, variant):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_lhi.policy.processor_lhi import make_lhi_pre_post_processors

    refs = variant.pop("refs", False)
    torch.manual_seed(0)
    cfg = make_config(refs=refs, stage="recovery", recovery_threshold=0.3, **variant)
    pol = LHIPolicy(cfg).eval()
    pre, post = make_lhi_pre_post_processors(cfg, dataset_stats=None)
    d = tmp_path / "ckpt"
    pol.save_pretrained(d)
    pre.save_pretrained(d)
    post.save_pretrained(d)
    pol2 = LHIPolicy.from_pretrained(d)
    pre2, post2 = make_pre_post_processors(pol2.config, pretrained_path=str(d))
    assert pol2.config.classifier == cfg.classifier and pol2.config.recovery_threshold == 0.3
    for t in range(6):
        o = obs(1, refs=refs, seed=t)
        o = {k: v[0] for k, v in o.items()}  # unbatched, as from an env; the preprocessor adds the batch dim
        a1 = post(pol.select_action(pre(dict(o))))
        a2 = post2(pol2.select_action(pre2(dict(o))))
        assert torch.equal(a1, a2)
    assert [h["p"] for h in pol.step_history] == [h["p"] for h in pol2.step_history]


def test_stage2_table_is_built_with_the_loaded_weights_when_the_policy_is_made(tmp_path, monkeypatch):
    """make_policy's from_pretrained(..., dataset_meta=...) builds the feature table from the checkpoint's extractor,
    before any forward; forward() then opens no dataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_lhi.policy import feature_table

    ds = make_dataset(tmp_path / "lhi", n_episodes=2, ep_len=6, lhi=True)
    torch.manual_seed(0)
    d = tmp_path / "s1"
    LHIPolicy(make_config(stage="insertion")).save_pretrained(d)
    torch.manual_seed(1)  # another initialisation: a table of it would not be the checkpoint's features
    pol = LHIPolicy.from_pretrained(
        d, config=make_config(stage="recovery", lstm_window=3), dataset_meta=ds.meta
    )
    assert pol._table is not None and pol._table.feats.shape[0] == len(ds)
    item = LeRobotDataset("local/lhi_test", root=ds.root)[4]
    batch = {k: v[None] for k, v in item.items() if torch.is_tensor(v)}
    torch.testing.assert_close(pol._table.feats[4], pol.features(batch)[0])

    def no_dataset(*args, **kwargs):
        raise AssertionError("forward() opened the dataset")

    monkeypatch.setattr(feature_table, "open_dataset", no_dataset)
    loss, _ = pol.train()(batch)
    assert torch.isfinite(loss)
    # a stage-2 policy made without the dataset has no table: forward says how to build one
    bare = LHIPolicy(make_config(stage="recovery", lstm_window=3)).train()
    with pytest.raises(RuntimeError, match="feature table, which is not built"):
        bare(batch)


# ---------------------------------------------------------------- missing features
def test_missing_features_are_named(tmp_path):
    meta = make_dataset(tmp_path / "noright", n_episodes=1, ep_len=2, drop=("observation.images.right",)).meta
    with pytest.raises(ValueError, match="observation.images.right"):
        LHIPolicy(make_config(), dataset_meta=meta)
    meta = make_dataset(
        tmp_path / "nolabels", n_episodes=1, ep_len=2, drop=("observation.intervention",)
    ).meta
    LHIPolicy(make_config(stage="insertion"), dataset_meta=meta)  # stage 1 does not need labels
    with pytest.raises(ValueError, match="observation.intervention"):
        LHIPolicy(make_config(stage="recovery"), dataset_meta=meta)
    cfg = make_config(refs=False)
    cfg.use_reference_images = True
    with pytest.raises(ValueError, match="observation.images.left_ref"):
        LHIPolicy(cfg)
    meta = make_dataset(tmp_path / "norefs", n_episodes=1, ep_len=2).meta
    with pytest.raises(ValueError, match="observation.images.left_ref"):
        LHIPolicy(make_config(refs=True), dataset_meta=meta)
    # labels and unused cameras are never policy inputs
    cfg = make_config(refs=True)
    cfg.use_reference_images = False
    cfg.input_features["observation.intervention"] = PolicyFeature(type=FeatureType.STATE, shape=(1,))
    LHIPolicy(cfg)
    assert LEFT_REF not in cfg.input_features and "observation.intervention" not in cfg.input_features


def test_image_keys_come_from_the_input_features():
    img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, 64, 64))
    a, b = "observation.images.cam_a", "observation.images.cam_b"
    cams = {a: img, b: img, a + "_ref": img, b + "_ref": img}
    out = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))}
    cfg = LHIConfig(input_features=dict(cams), output_features=out, device="cpu", use_reference_images=True)
    assert cfg.image_keys == (a, b, a + "_ref", b + "_ref")  # the pair in feature order, then its references
    pol = LHIPolicy(cfg).eval()
    g = torch.Generator().manual_seed(0)
    assert pol.select_action({k: torch.rand(1, 3, 64, 64, generator=g) for k in cams}).shape == (1, 3)
    cfg = LHIConfig(input_features=dict(cams), output_features=out, device="cpu")
    LHIPolicy(cfg)
    assert cfg.image_keys == (a, b) and set(cfg.input_features) == {a, b}  # unused references are no inputs
    # the recorder's pair wins over another camera; without features, the recorder's names
    cfg = LHIConfig(
        input_features={"observation.images.wrist": img, LEFT: img, RIGHT: img}, output_features=out
    )
    assert cfg.image_keys == (LEFT, RIGHT)
    assert LHIConfig(use_reference_images=True).image_keys == (LEFT, RIGHT, LEFT_REF, RIGHT_REF)
    three = {a: img, b: img, "observation.images.cam_c": img}
    with pytest.raises(ValueError, match="one stereo pair.*they have 3: observation.images.cam_a"):
        LHIPolicy(LHIConfig(input_features=three, output_features=out, device="cpu"))


@pytest.mark.parametrize("stage", ["insertion", "recovery"])
def test_loss_terms_combine_exactly_over_batches(stage):
    """validate scores a split by concatenating per-sample terms: equal to one forward over all frames."""
    torch.manual_seed(0)
    pol = LHIPolicy(make_config(stage=stage, classifier="frame", pos_weight=3.0)).eval()
    lab = torch.tensor([[1.0], [0.0], [0.0], [1.0], [0.0], [0.0]])
    full = obs(6) | {
        "action": torch.randn(6, 3) * 10,
        "observation.intervention": lab,
        "observation.recovery_steps": lab * 4,
    }
    with torch.no_grad():
        loss, info = pol(full)
        parts = [pol.loss_terms({k: v[i : i + 3] for k, v in full.items()}) for i in (0, 3)]
        loss2, info2 = pol.combine_loss_terms({k: torch.cat([p[k] for p in parts]) for k in parts[0]})
        per = pol(full, reduction="none")[0]
    assert torch.allclose(loss, loss2, atol=1e-6) and info.keys() == info2.keys()
    assert per.shape == (6,)


@pytest.mark.parametrize("mode", ["difference", "image"])
def test_reference_images_reach_the_extractor(mode):
    policy = LHIPolicy(make_config(refs=True, reference_mode=mode))
    batch = obs(refs=True)
    x_l, x_r = policy.model.eye_inputs(policy._images(batch))
    assert x_l.shape[1] == x_r.shape[1] == 6
    if mode == "difference":  # only the wire survives L - L^-1
        torch.testing.assert_close(x_l[:, 3:], batch[LEFT] - batch[LEFT_REF])
    # a different no-wire image changes the features: the reference path is live
    other = {**batch, LEFT_REF: torch.zeros_like(batch[LEFT_REF])}
    assert not torch.allclose(policy.features(batch), policy.features(other))


@pytest.mark.parametrize("refs", [False, True])
def test_stereo_false_feeds_the_left_eye_to_both_pathways(refs):
    torch.manual_seed(0)
    model = LHIPolicy(make_config(refs=refs, stereo=False)).model
    g = torch.Generator().manual_seed(0)
    left, right, left_ref, right_ref = (torch.rand(2, 3, 64, 64, generator=g) for _ in range(4))
    images = [left, right, left_ref, right_ref] if refs else [left, right]
    x_l, x_r = model.eye_inputs(images)
    assert torch.equal(x_l, x_r)  # no disparity: the right eye and its reference are never read
    other = [left, torch.rand(2, 3, 64, 64, generator=g)] + (
        [left_ref, torch.zeros_like(right_ref)] if refs else []
    )
    assert torch.equal(model.features(images), model.features(other))


def test_unknown_reference_mode_is_named():
    with pytest.raises(ValueError, match="'sum'"):
        make_config(refs=True, reference_mode="sum")


# ---------------------------------------------------------------- one normalisation and dropout rule for both
@pytest.mark.parametrize("extractor", ["cnn", "cnn2"])
def test_batchnorm_and_dropout_apply_to_both_extractors_alike(extractor):
    def norms(cfg):
        net = LHIPolicy(cfg).model.extractor
        return sum(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules()), net

    n_on, _ = norms(make_config(extractor=extractor))  # the default: BatchNorm in both networks
    n_off, net = norms(make_config(extractor=extractor, batchnorm=False))
    assert n_on >= 6 and n_off == 0
    x = obs()
    with (
        torch.no_grad()
    ):  # dropout 0 draws nothing from the generator: the same output and the same next draw
        torch.manual_seed(0)
        net.train()(x[LEFT], x[RIGHT])
        after_none = torch.rand(1)
        drop = LHIPolicy(make_config(extractor=extractor, batchnorm=False, dropout=0.5)).model.extractor
        drop.load_state_dict(net.state_dict())  # dropout has no weights: the same state dict
        assert torch.equal(drop.eval()(x[LEFT], x[RIGHT]), net.eval()(x[LEFT], x[RIGHT]))
        torch.manual_seed(0)
        out_a = drop.train()(x[LEFT], x[RIGHT])
        assert not torch.equal(torch.rand(1), after_none)  # it drew its masks
        assert not torch.equal(out_a, net.train()(x[LEFT], x[RIGHT]))


@pytest.mark.parametrize("value", [-0.1, 1.0, float("nan")])
def test_a_bad_dropout_is_named(value):
    with pytest.raises(ValueError, match="--policy.dropout"):
        make_config(dropout=value)
