"""The pipeline's plan (what it runs, on which episodes) — the end-to-end run is tests/test_reproduce_micro.py."""

import json
import os
import re
from dataclasses import replace
from pathlib import Path

import pytest

from lerobot_lhi.experiments import reproduce
from lerobot_lhi.experiments.peers import peer_policy_args
from lerobot_lhi.experiments.plan import PRESETS, STAGE2, STUDY, TABLE4, WARMUP_FRACTION, replica_name
from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig
from lerobot_lhi.experiments.stages import train as training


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


@pytest.mark.parametrize("preset", ["full", "long", "paper", "micro"])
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
        assert ("proposed+ref", "room", light, None, False) in evals and (
            "proposed",
            "room",
            light,
            None,
            False,
        ) in evals
    for peer in PRESETS[preset].peers:
        assert (peer, "lab", "curtain", None, False) in evals
    names = [n for n, _ in pipe.steps()]
    assert len(names) == len(set(names))
    # data flows one way: every step comes after the steps it reads, and waits for them (``needs``)
    for cond in ("lab", "room"):
        cnn2, weak = (
            ("train_proposed", "train_weak") if cond == "lab" else ("train_room_proposed", "train_room_weak")
        )
        manual, lhi = f"record_manual_{cond}", f"record_lhi_{cond}"
        assert names.index(manual) < names.index(weak) < names.index(cnn2) < names.index(lhi)
        assert manual in _reads(pipe, weak) and weak in _reads(pipe, cnn2)
        # the LHI set is recorded by the CNN² run's first epoch while the rest of that run trains
        assert weak in _reads(pipe, lhi) and cnn2 not in _reads(pipe, lhi)
    assert {"record_lhi_lab", "train_proposed"} <= _reads(pipe, "train_proposed+sub")
    assert {"record_lhi_lab", "train_baseline"} <= _reads(pipe, "train_baseline+sub")
    assert {"record_lhi_room", "train_room_proposed+ref"} <= _reads(pipe, "train_room_proposed+ref+sub")
    for ev in pipe.evaluations():
        assert f"train_{ev.run}" in _reads(pipe, f"eval_{ev.key}")
    assert set(names[:-1]) <= _reads(pipe, "report")
    # a selected-threshold evaluation comes after its whole validation sweep
    keys = [e.key for e in pipe.evaluations()]
    assert max(keys.index(f"val_proposed+sub_curtain_{t}") for t in PRESETS[preset].thresholds) < keys.index(
        "proposed+sub_curtain_selected"
    )
    for t in PRESETS[preset].thresholds:
        assert f"eval_val_proposed+sub_curtain_{t}" in _reads(pipe, "eval_proposed+sub_curtain_selected")


def _reads(pipe, step: str) -> set[str]:
    """Every step ``step`` waits for, directly or not (a step without listed needs waits for all before it)."""
    names = [n for n, _ in pipe.steps()]
    seen, todo = set(), [step]
    while todo:
        n = todo.pop()
        for m in pipe.needs.get(n, names[: names.index(n)]):
            assert names.index(m) < names.index(n), f"{n} waits for {m}, which comes after it"
            if m not in seen:
                seen.add(m)
                todo.append(m)
    return seen


@pytest.mark.parametrize("preset", list(PRESETS))
def test_every_manual_set_model_gets_the_same_samples(preset):
    """The budget rule, applied identically: ours and the peers see the same number of training samples."""
    p = PRESETS[preset]
    ours = p.stage1_steps * p.batch_size
    for _ in p.peers:
        assert p.peer_steps * p.peer_batch_size >= ours > (p.peer_steps - 1) * p.peer_batch_size


def test_the_parallax_ablation_feeds_one_eye(tmp_path):
    from lerobot_lhi.experiments.plan import ABLATION

    assert "--policy.stereo=false" in ABLATION.policy_args() and ABLATION.extractor == "cnn2"


def test_peer_args_never_download_weights():
    for peer in ("act", "diffusion"):
        assert "--policy.pretrained_backbone_weights=null" in peer_policy_args(peer, 64)


def _lr_curve(scheduler_cfg, steps: int, built_for: int | None = None) -> list[float]:
    """The learning rate (relative to the peak) at every step of a run, as lerobot-train's scheduler steps it."""
    import torch

    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    sched = scheduler_cfg.build(opt, built_for or steps)
    lrs = []
    for _ in range(steps):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return lrs


@pytest.mark.parametrize("steps", [50, 300, 600])
def test_every_model_follows_one_learning_rate_schedule(steps):
    """Ours, ACT and Diffusion: the same warm-up share and cosine decay to zero at the run's last step, step for
    step; ours also when its run is built for a stop on the way (the weak model's first epoch) and resumed."""
    import draccus
    from lerobot.optim.schedulers import CosineAnnealingWithWarmupSchedulerConfig
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    from lerobot_lhi.experiments.plan import lhi_schedule
    from lerobot_lhi.policy.configuration_lhi import LHIConfig

    def policy_args(args: list[str]) -> list[str]:
        return [
            a.replace("--policy.", "--", 1)
            for a in args
            if a.startswith("--policy.") and not a.startswith("--policy.type")
        ]

    ours = draccus.parse(LHIConfig, args=policy_args(lhi_schedule(steps))).get_scheduler_preset()
    diffusion = draccus.parse(DiffusionConfig, args=policy_args(peer_policy_args("diffusion", 64, steps)))
    act = _flags(peer_policy_args("act", 64, steps))
    assert act["scheduler.type"] == "cosine_annealing_with_warmup"
    act_sched = CosineAnnealingWithWarmupSchedulerConfig(
        num_warmup_steps=int(act["scheduler.num_warmup_steps"])
    )
    reference = _lr_curve(act_sched, steps)
    assert reference[-1] < 1e-2 and max(reference) == pytest.approx(1.0, abs=0.02)
    for curve in (
        _lr_curve(ours, steps),
        _lr_curve(ours, steps, built_for=steps // 3),
        _lr_curve(diffusion.get_scheduler_preset(), steps),
    ):
        assert curve == pytest.approx(reference, abs=1e-9)
    # unpinned, a run built for a stop decays there
    assert _lr_curve(LHIConfig(lr_schedule="cosine").get_scheduler_preset(), steps, steps // 3)[
        steps // 3 :
    ] != pytest.approx(reference[steps // 3 :], abs=1e-3)


@pytest.mark.parametrize("peer", ["act", "diffusion"])
def test_the_peers_read_the_two_eyes_and_the_gripper_position_only(peer):
    """What our lab models read (plus LeRobot's robot state): never the no-wire cameras or a label column."""
    import draccus
    from lerobot.configs.types import FeatureType
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    args = [
        a.replace("--policy.", "--", 1)
        for a in peer_policy_args(peer, 96)
        if a.startswith("--policy.") and not a.startswith("--policy.type")
    ]
    cfg = draccus.parse({"act": ACTConfig, "diffusion": DiffusionConfig}[peer], args=args)
    assert {k: (f.type, tuple(f.shape)) for k, f in cfg.input_features.items()} == {
        "observation.images.left": (FeatureType.VISUAL, (3, 96, 96)),
        "observation.images.right": (FeatureType.VISUAL, (3, 96, 96)),
        "observation.state": (FeatureType.STATE, (3,)),
    }
    with pytest.raises(ValueError, match="'pi0'"):
        peer_policy_args("pi0", 64)


def test_quick_runs_every_table_with_table1_replicated_and_the_room_once(tmp_path):
    """`make reproduce`: Tables 1-3 in the lab, Table 1's two models in 3 replicas, and Table 4 in the room (CNN²
    with and without the no-wire images, the LSTM10 + no-wire sub-modules at §4.6's threshold, under the three
    lightings), the room's models trained once: full's room steps without their replicas."""
    pipe = Pipeline(ReproduceConfig(preset="quick", output_dir=tmp_path))
    evals = pipe.evaluations()
    lab = [e for e in evals if e.condition == "lab"]
    room = [e for e in evals if e.condition == "room"]
    assert all(e.lighting == "curtain" for e in lab)
    assert {e.variant for e in lab} == {"baseline", "proposed", "baseline+sub", "proposed+sub"}
    assert all(e.validation for e in lab if isinstance(e.threshold, float))
    assert {(e.variant, e.replica) for e in lab if not e.validation and e.threshold is None} == {
        (v, r) for v in ("baseline", "proposed") for r in range(3)
    }
    assert sorted((e.variant, e.run, e.lighting, e.threshold, e.replica) for e in room) == sorted(
        (v, f"room_{v}", light, 0.5 if v.endswith("+sub") else None, 0)
        for v in ("proposed", "proposed+ref", "proposed+ref+sub")
        for light in TABLE4
    )
    assert not any(e.validation for e in room)
    names = [n for n, _ in pipe.steps()]
    room_steps = [n for n in names if "room" in n or any(f"_{light}_" in n for light in TABLE4)]
    full = [n for n, _ in Pipeline(ReproduceConfig(preset="full", output_dir=tmp_path / "f")).steps()]
    assert room_steps == [n for n in full if n in room_steps] and "train_room_proposed_seed1" in full
    assert {"record_manual_room", "record_lhi_room", "train_room_proposed+ref+sub"} <= set(room_steps)
    assert not [n for n in room_steps if "_seed" in n]
    # the room's chain is planned before Table 1's other replicas, which fill the second lane beside it
    assert names.index("train_room_proposed+ref+sub") < names.index("train_baseline_seed1")


@pytest.mark.parametrize("preset", ["standard", "full", "long", "paper", "micro"])
def test_the_hg_dagger_peer_trains_on_the_lhi_set_and_is_evaluated_on_the_same_seeds(tmp_path, preset):
    pipe = Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path))
    assert pipe.hg_peers() == ("act+hg",)
    names = [n for n, _ in pipe.steps()]
    assert (
        names.index("record_lhi_lab")
        < names.index("build_hg_lab")
        < names.index("train_act+hg")
        < names.index("eval_act+hg_curtain_None")
    )
    assert (
        {"record_manual_lab", "record_lhi_lab"}
        <= _reads(pipe, "build_hg_lab")
        <= _reads(pipe, "train_act+hg")
    )
    evals = {e.variant: e for e in pipe.evaluations() if not e.validation}
    # the same scene, lighting and seeds as the manual-only peer and our stage-1 models
    assert (evals["act+hg"].condition, evals["act+hg"].lighting) == (
        evals["act"].condition,
        evals["act"].lighting,
    )
    assert evals["act+hg"].run == "act+hg"


def test_standard_is_the_fair_comparison_and_full_adds_only_the_room(tmp_path):
    """standard: every lab model of the fair comparison (ours, the ablation, the peers, the HG-DAgger peer) and the
    size curve, no room; full: the same steps, the same commands' plan, plus Table 4's room steps only."""
    std = [n for n, _ in Pipeline(ReproduceConfig(preset="standard", output_dir=tmp_path / "s")).steps()]
    full = [n for n, _ in Pipeline(ReproduceConfig(preset="full", output_dir=tmp_path / "f")).steps()]
    assert not any("room" in n for n in std)
    for step in (
        "train_proposed-mono",
        "train_act",
        "train_diffusion",
        "train_act+hg",
        "eval_proposed_64px_curtain_None",
        "eval_baseline_96px_curtain_None",
    ):
        assert step in std
    room = lambda n: "room" in n or any(f"_{light}_" in n for light in TABLE4)  # noqa: E731  (Table 4's lightings)
    assert [n for n in full if n in std] == std and all(room(n) for n in full if n not in std)
    assert replace(PRESETS["full"], conditions=PRESETS["standard"].conditions) == PRESETS["standard"]


def test_quick_has_no_hg_dagger_peer(tmp_path):
    pipe = Pipeline(ReproduceConfig(preset="quick", output_dir=tmp_path))
    assert pipe.hg_peers() == () and "build_hg_lab" not in [n for n, _ in pipe.steps()]


def _flags(cmd: list[str]) -> dict[str, str]:
    return dict(a[2:].split("=", 1) for a in cmd if a.startswith("--") and "=" in a)


@pytest.mark.parametrize("preset", list(PRESETS))
def test_one_budget_and_one_checkpoint_rule_for_every_manual_set_model(tmp_path, preset, monkeypatch):
    """The training commands the pipeline would run (not run): the same samples seen, the same number of saved
    checkpoints and a validation split for every model trained on a manual set, ours and LeRobot's alike; the
    HG-DAgger peer reads the manual split plus the LHI training episodes' segments and never the LHI test split."""
    import lerobot_lhi.policy.validate as validate

    p = PRESETS[preset]
    pipe = Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path))
    cmds, selected = {}, {}

    # record the command; leave the checkpoint a real run would leave at its last step
    def fake_run(step, cmd):
        cmds[step] = cmd
        f = _flags(cmd)
        if "output_dir" in f:
            (Path(f["output_dir"]) / "checkpoints" / f"{int(f['steps']):06d}" / "pretrained_model").mkdir(
                parents=True
            )

    monkeypatch.setattr(pipe, "execute", fake_run)
    # the weak model: CNN²'s step 1, kept
    monkeypatch.setattr(training, "epoch_steps", lambda ws, dataset, episodes: 1)
    monkeypatch.setattr(
        validate,
        "select_best",
        lambda run_dir, root, repo, episodes, **kw: selected.__setitem__(Path(run_dir).name, episodes),
    )
    m_train, m_val, _ = pipe.split(p.manual_episodes, 0.1)
    l_train, l_val, l_test = pipe.split(p.lhi_episodes, 0.1, 0.1)
    n = p.manual_episodes  # the HG set's index as build_hg_set writes it: one segment per LHI split
    segs = [{"episode": e, "start": 1, "stop": 4} for e in (l_train[0], l_val[0], l_test[0])]
    pipe.dataset("hg_lab").mkdir(parents=True)
    (pipe.dataset("hg_lab") / "hg_set.json").write_text(json.dumps({"manual_episodes": n, "segments": segs}))
    runs = [v.run for v in pipe.stage1_variants() if v.condition in p.conditions] + [
        *p.peers,
        *pipe.hg_peers(),
    ]
    runs += [f"{model}_{size}px" for size in p.sizes for model in ("baseline", "proposed")]  # the size curve
    for name, fn in pipe.steps():
        if name.removeprefix("train_") in runs:
            fn()
    ours, n_checkpoints = p.stage1_steps * p.batch_size, set()
    for run in runs:
        f = _flags(cmds.get(f"train_{run}_to_1", cmds[f"train_{run}"]))
        steps, batch, freq = (
            int(_flags(cmds[f"train_{run}"])["steps"]),
            int(f["batch_size"]),
            int(f["save_freq"]),
        )
        assert ours <= steps * batch < ours + batch, run
        # one schedule for every model: warm-up over the same share of its run, then cosine decay to zero at its end
        warmup = max(1, round(steps * WARMUP_FRACTION))
        if run.startswith("diffusion"):  # its own preset's cosine (diffusers'), our warm-up
            assert int(f["policy.scheduler_warmup_steps"]) == warmup, run
        # its preset has no schedule: LeRobot's cosine with warm-up, given explicitly
        elif run.startswith("act"):
            assert f["use_policy_training_preset"] == "false" and f["optimizer.type"] == "adamw", run
            assert f["scheduler.type"] == "cosine_annealing_with_warmup", run
            assert int(f["scheduler.num_warmup_steps"]) == warmup, run
        else:  # ours: the horizon pinned at the run's end, also in the first half of a run kept on the way
            assert f["policy.lr_schedule"] == "cosine" and int(f["policy.lr_warmup_steps"]) == warmup, run
            assert int(f["policy.lr_decay_steps"]) == steps, run
        n_checkpoints.add(len([s for s in range(1, steps + 1) if s % freq == 0 or s == steps]))
        train = json.loads(f["dataset.episodes"])
        assert selected[run] and not set(selected[run]) & set(train), run  # selected on held-out episodes
    assert len(n_checkpoints) == 1
    # the CNN² run stops after its first epoch, resumes to the same budget, leaves the weak model
    for cond in p.conditions if p.submodules else ():
        run = "proposed" if cond == "lab" else "room_proposed"
        resume = _flags(cmds[f"train_{run}"])
        assert resume["resume"] == "true" and resume["config_path"].startswith(
            str(tmp_path / "train" / run / "checkpoints" / "000001")
        )
        assert pipe.checkpoint("weak" if cond == "lab" else "room_weak").resolve().parent.name == "000001"
    for hg in pipe.hg_peers():
        assert json.loads(_flags(cmds[f"train_{hg}"])["dataset.episodes"]) == m_train + [n]
        assert selected[hg] == m_val + [n + 1]  # the LHI test episode's segment (n + 2) is never read
        assert _flags(cmds[f"train_{hg}"])["dataset.root"].endswith("hg_lab")


@pytest.mark.parametrize("preset", list(PRESETS))
def test_every_evaluation_runs_one_env_per_batch(tmp_path, preset, monkeypatch):
    """lerobot-eval steps every env of a batch until its last episode ends: in a batch of two, an episode's frames
    and numerics would depend on its partner's. Every evaluation (validation sweep and table cell) runs one env per
    batch, its preset's number of episodes, from its seeds' start."""
    p = PRESETS[preset]
    pipe = Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path))
    cmds = {}
    monkeypatch.setattr(pipe, "execute", lambda step, cmd: cmds.__setitem__(step, cmd))
    steps = dict(pipe.steps())
    fixed = [ev for ev in pipe.evaluations() if ev.threshold != "selected"]
    assert any(ev.validation for ev in fixed) == p.submodules and any(not ev.validation for ev in fixed)
    for ev in fixed:
        steps[f"eval_{ev.key}"]()
        f = _flags(cmds[f"eval_{ev.key}"])
        assert f["eval.batch_size"] == "1" and f["eval.use_async_envs"] == "false", ev.key
        assert f["eval.n_episodes"] == str(p.val_episodes if ev.validation else p.eval_episodes), ev.key
        assert f["seed"] == str(200_000 if ev.validation else 100_000), ev.key
        # one trigger rule for every model with sub-modules, none for a stage-1 model
        rule = {k: f.get(f"policy.{k}") for k in ("trigger_min_frames", "trigger_refractory_steps")}
        if ev.threshold is None:
            assert set(rule.values()) == {None}, ev.key
        else:
            assert rule == {
                "trigger_min_frames": str(p.trigger_min_frames),
                "trigger_refractory_steps": str(p.trigger_refractory_steps),
            }, ev.key


def test_a_finished_run_whose_scoring_failed_is_scored_again_not_retrained(tmp_path, monkeypatch):
    import lerobot_lhi.policy.validate as validate

    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path))
    ran, scored = [], []
    monkeypatch.setattr(pipe, "execute", lambda step, cmd: ran.append(step))
    monkeypatch.setattr(validate, "select_best", lambda run_dir, *a, **kw: scored.append(Path(run_dir).name))
    state = tmp_path / "train" / "k" / "checkpoints" / "000004" / "training_state"
    state.mkdir(parents=True)
    training.run(
        pipe, "k", "manual_lab", [0], 4, ["--policy.type=act"], [1]
    )  # no final training state: trains
    assert ran == ["train_k"] and scored == ["k"]
    state.mkdir(parents=True)
    (state / "training_step.json").write_text('{"step": 4}')
    training.run(pipe, "k", "manual_lab", [0], 4, ["--policy.type=act"], [1])
    assert ran == ["train_k"] and scored == ["k", "k"]


def test_a_resumed_run_interrupted_resumes_from_the_kept_checkpoint_again(tmp_path, monkeypatch):
    """The weak step ran (the CNN² run stopped at its epoch, the checkpoint kept), the resume was killed after it
    saved a later checkpoint: rerunning the CNN² step resumes from the kept checkpoint, without the later one, and
    leaves only the unbroken run's checkpoints."""
    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path))
    cmds = []

    def fake_run(step, cmd):
        cmds.append((step, cmd))
        f = _flags(cmd)
        if "output_dir" in f:
            (Path(f["output_dir"]) / "checkpoints" / f"{int(f['steps']):06d}" / "pretrained_model").mkdir(
                parents=True
            )
            (
                Path(f["output_dir"])
                / "checkpoints"
                / f"{int(f['steps']):06d}"
                / "pretrained_model"
                / "train_config.json"
            ).write_text("{}")

    monkeypatch.setattr(pipe, "execute", fake_run)
    policy, branch = ["--policy.type=lhi"], ("k_weak", lambda: 5)
    training.run_branch(
        pipe, "k", "manual_lab", [0], 12, policy, branch
    )  # save_freq 12 // 2 = 6: step 5 is not kept
    ckpts = tmp_path / "train" / "k" / "checkpoints"
    (ckpts / "000006" / "pretrained_model").mkdir(parents=True)  # what the killed resume left
    cmds.clear()
    training.run(pipe, "k", "manual_lab", [0], 12, policy, branch=branch)
    assert [s for s, _ in cmds] == ["train_k"]  # the kept checkpoint was there: no second first part
    resume = _flags(cmds[0][1])
    assert resume["resume"] == "true" and resume["config_path"] == str(
        ckpts / "000005" / "pretrained_model" / "train_config.json"
    )
    # the later one went before resuming
    assert not (ckpts / "000006").exists() and not (ckpts / "000005").exists()
    assert (tmp_path / "train" / "k_weak" / "checkpoints" / "000005" / "pretrained_model").is_dir()
    assert pipe.checkpoint("k_weak").resolve().parent.name == "000005"


def test_an_interrupted_run_resumes_from_its_last_complete_checkpoint(tmp_path, monkeypatch):
    """A run killed after saving step 6 and inside the save of step 12 (weights written, no training state yet) goes
    on from step 6 with LeRobot's resume, the cut-short save removed; one killed before its first save starts over."""
    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path))
    cmds = []
    monkeypatch.setattr(pipe, "execute", lambda step, cmd: cmds.append((step, cmd)))
    ckpts = tmp_path / "train" / "k" / "checkpoints"
    (ckpts / "000006" / "training_state").mkdir(parents=True)
    (ckpts / "000006" / "training_state" / "training_step.json").write_text('{"step": 6}')
    (ckpts / "000012" / "pretrained_model").mkdir(parents=True)
    training.run(pipe, "k", "manual_lab", [0], 18, ["--policy.type=lhi"])
    resume = _flags(cmds[0][1])
    assert resume["resume"] == "true" and resume["steps"] == "18"
    assert resume["config_path"] == str(ckpts / "000006" / "pretrained_model" / "train_config.json")
    assert not (ckpts / "000012").exists() and (ckpts / "000006").is_dir()
    cmds.clear()
    # no state yet
    (tmp_path / "train" / "j" / "checkpoints" / "000006" / "pretrained_model").mkdir(parents=True)
    training.run(pipe, "j", "manual_lab", [0], 18, ["--policy.type=lhi"])
    fresh = _flags(cmds[0][1])
    assert "resume" not in fresh and fresh["output_dir"] == str(tmp_path / "train" / "j")
    assert not (tmp_path / "train" / "j").exists()  # lerobot-train (faked here) would make it anew


@pytest.mark.parametrize("preset", [p for p in PRESETS if PRESETS[p].submodules])
def test_steps_that_read_nothing_of_each_other_may_run_at_once(tmp_path, preset):
    """The stage-1 runs, the LHI recording beside the rest of the CNN² run, the stage-2 runs and the evaluations of
    different models: none waits for another; a stage-2 run and its own stage-1 run never run at once."""
    pipe = Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path))
    independent = lambda a, b: a not in _reads(pipe, b) and b not in _reads(pipe, a)  # noqa: E731
    assert independent("train_baseline", "train_proposed") and independent("train_baseline", "train_weak")
    assert independent("record_lhi_lab", "train_proposed") and independent("record_lhi_lab", "train_baseline")
    assert independent("train_baseline+sub", "train_proposed+sub")
    assert not independent("train_baseline", "train_baseline+sub")
    assert independent("eval_baseline_curtain_None", "train_proposed+sub")
    t = PRESETS[preset].thresholds
    assert independent(f"eval_val_baseline+sub_curtain_{t[0]}", f"eval_val_baseline+sub_curtain_{t[-1]}")


def test_steps_run_at_once_and_a_failure_waits_for_its_siblings(tmp_path):
    import threading
    import time

    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path, parallel_runs=2))
    barrier, seen = threading.Barrier(2, timeout=20), []

    def together(name, fail=False):
        def fn():
            seen.append((name, pipe.lane.threads))
            barrier.wait()  # BrokenBarrierError unless both steps are running at the same time
            if fail:
                raise RuntimeError(f"{name} failed")
            time.sleep(0.2)

        return fn

    pipe.steps = lambda: [("a", together("a")), ("b", together("b")), ("c", lambda: seen.append(("c", None)))]
    pipe.needs = {"a": (), "b": ()}  # c lists none: it waits for both
    pipe.run()
    assert sorted(seen[:2]) == [
        ("a", max(1, (os.cpu_count() or 1) // 2)),
        ("b", max(1, (os.cpu_count() or 1) // 2)),
    ]
    assert seen[2] == ("c", None) and all(pipe.marker(n).exists() for n in "abc")

    for n in "abc":
        pipe.marker(n).unlink()
    seen.clear()
    barrier.reset()
    pipe.steps = lambda: [
        ("a", together("a", fail=True)),
        ("b", together("b")),
        ("c", lambda: seen.append(("c", None))),
    ]
    with pytest.raises(RuntimeError, match="a failed"):
        pipe.run()
    assert pipe.marker("b").exists() and not pipe.marker("a").exists() and ("c", None) not in seen


def test_a_step_starts_as_soon_as_what_it_reads_is_done(tmp_path):
    """c reads a only: it starts while b (earlier in the plan, unrelated) still runs; d reads c and b."""
    import threading

    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path, parallel_runs=2))
    c_ran, order = threading.Event(), []

    def b():
        assert c_ran.wait(20), "c did not start while b was running"
        order.append("b")

    pipe.steps = lambda: [
        ("a", lambda: order.append("a")),
        ("b", b),
        ("c", lambda: (order.append("c"), c_ran.set())),
        ("d", lambda: order.append("d")),
    ]
    pipe.needs = {"a": (), "b": (), "c": ("a",), "d": ("b", "c")}
    pipe.run()
    assert order.index("c") < order.index("b") < order.index("d") and order.index("a") < order.index("c")


def test_a_recording_keeps_the_no_wire_pair_where_a_model_reads_it(tmp_path, monkeypatch):
    """The room's sets keep the no-wire cameras (Table 4's models read them), the lab's do not: no lab model reads
    them, LeRobot's peers included."""
    pipe = Pipeline(ReproduceConfig(preset="full", output_dir=tmp_path))
    cmds = {}
    monkeypatch.setattr(pipe, "execute", lambda step, cmd: cmds.__setitem__(step, cmd))
    monkeypatch.setattr(pipe, "checkpoint", lambda run: tmp_path / run)
    for name, fn in pipe.steps():
        if name.startswith("record_"):
            fn()
    refs = {step: _flags(cmd)["env.reference_images"] for step, cmd in cmds.items()}
    # manual + LHI in each condition, the size curve's two, the robustness step's randomized lab pair
    assert len(refs) == 8 and refs == {s: "true" if "room" in s else "false" for s in refs}
    lab = [v for v in pipe.stage1_variants() + STAGE2 if v.condition == "lab"]
    assert lab and not any(
        v.reference_images or "--policy.use_reference_images=true" in v.policy_args() for v in lab
    )
    assert not any(
        "_ref" in k
        for peer in ("act", "diffusion")
        for k in _flags(peer_policy_args(peer, 128))["policy.input_features"].split('"')
        if k.startswith("observation")
    )


@pytest.mark.parametrize("preset", ["standard", "full"])
def test_the_size_curve_rerenders_the_same_episodes_and_keeps_every_rule(tmp_path, preset, monkeypatch):
    """Each size of the curve: the lab's manual seeds recorded again at that size, the baseline CNN and CNN² trained
    on it with the stage-1 budget and validation split, and evaluated at that size on the evaluation seeds."""
    import lerobot_lhi.policy.validate as validate

    p = PRESETS[preset]
    assert p.sizes and p.image_size not in p.sizes
    pipe = Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path))
    cmds = {}
    monkeypatch.setattr(pipe, "execute", lambda step, cmd: cmds.__setitem__(step, cmd))
    monkeypatch.setattr(validate, "select_best", lambda *a, **kw: None)
    steps = dict(pipe.steps())
    steps["record_manual_lab"]()
    evals = {e.key: e for e in pipe.evaluations()}
    lab = _flags(cmds["record_manual_lab"])
    for size in p.sizes:
        steps[f"record_manual_lab_{size}px"]()
        rec = _flags(cmds[f"record_manual_lab_{size}px"])
        assert rec["env.image_size"] == str(size) and rec["dataset.root"].endswith(f"manual_lab_{size}px")
        assert {
            k: v for k, v in rec.items() if k not in ("env.image_size", "dataset.root", "dataset.repo_id")
        } == {k: v for k, v in lab.items() if k not in ("env.image_size", "dataset.root", "dataset.repo_id")}
        for model, extractor in (("baseline", "cnn"), ("proposed", "cnn2")):
            steps[f"train_{model}_{size}px"]()
            f = _flags(cmds[f"train_{model}_{size}px"])
            assert f["policy.extractor"] == extractor and f["dataset.root"].endswith(f"manual_lab_{size}px")
            assert int(f["steps"]) * int(f["batch_size"]) == p.stage1_steps * p.batch_size
            ev = evals[f"{model}_{size}px_curtain_None"]
            steps[f"eval_{ev.key}"]()
            assert Path(cmds[f"eval_{ev.key}"][0]).name == "lerobot-eval"
            flags = _flags(cmds[f"eval_{ev.key}"])
            assert flags["output_dir"] == str(tmp_path / "eval" / ev.key)
            assert flags["env.image_size"] == str(size) and flags["seed"] == str(100_000)
            assert flags["policy.path"].startswith(str(tmp_path / "train" / f"{model}_{size}px"))


def test_only_runs_the_named_steps_then_the_report(tmp_path):
    from lerobot_lhi.errors import UserError

    ran = []
    names = (
        "record_manual_lab",
        "train_act",
        "build_hg_lab",
        "train_act+hg",
        "train_baseline_32px",
        "latency",
        "report",
    )
    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path, only="hg, px"))
    pipe.steps = lambda: [(n, lambda n=n: ran.append(n)) for n in names]
    pipe.run()
    assert ran == ["build_hg_lab", "train_act+hg", "train_baseline_32px", "latency", "report"]
    assert set(json.loads((tmp_path / "timing.json").read_text())) == set(ran)
    ran.clear()  # a whole name selects that step alone, not the longer names that contain it
    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path / "exact", only="train_act, 32px"))
    pipe.steps = lambda: [(n, lambda n=n: ran.append(n)) for n in names]
    pipe.run()
    assert ran == ["train_act", "train_baseline_32px", "latency", "report"]
    with pytest.raises(
        UserError, match="--only: got 'nothing'.*runs: record_manual_lab, train_weak, train_baseline"
    ):
        Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path, only="nothing")).run()


def test_the_wall_time_estimate_replays_the_pipelines_scheduling_rule():
    """benchmarks/estimate_preset.py: a step starts when its needs are done, the earliest ready step first, at most
    `lanes` at once; a step without listed needs waits for every step before it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "estimate_preset", Path(__file__).parents[1] / "benchmarks" / "estimate_preset.py"
    )
    est = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(est)
    order = ["rec", "train_a", "train_b", "eval_a", "report"]
    needs = {"rec": (), "train_a": ("rec",), "train_b": ("rec",), "eval_a": ("train_a",)}
    secs = {"rec": 10, "train_a": 30, "train_b": 50, "eval_a": 20, "report": 1}
    assert est.replay(order, needs, secs, lanes=2) == 10 + 50 + 1  # eval_a runs beside train_b
    assert est.replay(order, needs, secs, lanes=1) == sum(secs.values())
    with pytest.raises(RuntimeError, match="wait for steps"):
        est.replay(["x", "y"], {"x": ("y",), "y": ("x",)}, {}, lanes=2)


def test_the_wall_time_estimate_times_the_robust_preset_from_a_quick_run(tmp_path):
    """A quick run's step times time every step of ``robust`` but the suite's two in-process reports: a replica
    by its replica 0, a randomized twin by its nominal twin, a suite cell by its model replica's table evaluation."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "estimate_preset", Path(__file__).parents[1] / "benchmarks" / "estimate_preset.py"
    )
    est = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(est)
    quick = [n for n, _ in Pipeline(ReproduceConfig(preset="quick", output_dir=tmp_path / "q")).steps()]
    pipe = Pipeline(ReproduceConfig(preset="robust", output_dir=tmp_path / "r"))
    seconds, stood_in = est.step_times(pipe, {n: float(i + 1) for i, n in enumerate(quick)})
    assert [n for n, _ in pipe.steps() if n not in seconds] == ["robustness_table1", "robustness_table3"]
    assert stood_in["train_proposed+sub_seed2"] == "train_proposed+sub"
    assert stood_in["train_proposed+sub_rand_seed1"] == "train_proposed+sub"
    assert stood_in["record_lhi_lab_rand"] == "record_lhi_lab"
    assert stood_in["eval_val_proposed+sub_rand_curtain_0.7_seed2"] == "eval_val_proposed+sub_curtain_0.7"
    assert stood_in["robust_baseline_rand_lighting_2_seed1"] == "eval_baseline_curtain_None_seed1"
    assert stood_in["robust_proposed+sub_image_corruption_1"] == "eval_proposed+sub_curtain_selected"
    assert stood_in["robust_proposed+sub_rand_nominal_seed2"] == "eval_proposed+sub_curtain_selected"


def test_the_pipelines_commands_opt_in_to_the_reading_patches(tmp_path):
    """Installing the plugin leaves LeRobot alone; the pipeline's own commands (ours and the peers' lerobot-train
    runs alike) ask for the reading patches, and a command's log holds what it printed."""
    import sys

    from lerobot_lhi.lerobot_compat.reading import READING_PATCHES_ENV

    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path))
    pipe.execute(
        "probe",
        [sys.executable, "-c", f"import os; print('patches', os.environ.get({READING_PATCHES_ENV!r}))"],
    )
    assert "patches 1" in (tmp_path / "logs" / "probe.log").read_text()


def test_the_budget_preset_trains_the_study_beside_table1_and_no_lhi_set(tmp_path, monkeypatch):
    """``--preset=budget``: Table 1's two models and every study model, 3 replicas each on quick's manual set, each
    replica evaluated on Table 1's seeds right after it is trained; its own settings and budget in its command, the
    schedule's horizon at its own last step; no LHI set, weak model or sub-modules."""
    import lerobot_lhi.policy.validate as validate

    pipe = Pipeline(ReproduceConfig(preset="budget", output_dir=tmp_path))
    steps = pipe.steps()
    names = [n for n, _ in steps]
    assert not [n for n in names if "lhi" in n or "weak" in n or "+sub" in n or n == "classifier"]
    for v in ({"name": "baseline"}, {"name": "proposed"}, *({"name": v.name} for v in STUDY)):
        for r in range(3):
            run = replica_name(v["name"], r)
            i = names.index(f"train_{run}")
            assert names[i + 1] == f"eval_{run.replace(v['name'], v['name'] + '_curtain_None', 1)}"
    evals = {(e.variant, e.replica) for e in pipe.evaluations()}
    assert {(v.name, r) for v in STUDY for r in range(3)} <= evals
    cmds = {}

    def fake_run(step, cmd):
        cmds[step] = cmd
        f = _flags(cmd)
        (Path(f["output_dir"]) / "checkpoints" / f"{int(f['steps']):06d}" / "pretrained_model").mkdir(
            parents=True
        )

    monkeypatch.setattr(pipe, "execute", fake_run)
    monkeypatch.setattr(validate, "select_best", lambda *a, **kw: None)
    wanted = {
        "train_baseline",
        "train_proposed-nobn",
        "train_baseline@4800",
        "train_proposed@28800_seed2",
        "train_proposed-authors",
        "train_baseline-mono",
    }
    for name, fn in steps:
        if name in wanted:
            fn()
    flags = {k.removeprefix("train_"): _flags(c) for k, c in cmds.items()}
    for run, steps_, extra in (
        ("baseline", 300, {}),
        ("proposed-nobn", 300, {"policy.batchnorm": "false", "policy.extractor": "cnn2"}),
        ("baseline@4800", 150, {"policy.extractor": "cnn"}),
        ("proposed@28800_seed2", 900, {"seed": "2"}),
        ("proposed-authors", 300, {"policy.cnn2_diff_every_layer": "false", "policy.dropout": "0.5"}),
        ("baseline-mono", 300, {"policy.stereo": "false", "policy.extractor": "cnn"}),
    ):
        f = flags[run]
        assert int(f["steps"]) == steps_ and int(f["policy.lr_decay_steps"]) == steps_, run
        assert int(f["save_freq"]) == steps_ // 6, run
        assert {k: f[k] for k in extra} == extra, run
        assert "policy.batchnorm" not in f or run.endswith("nobn"), (
            run
        )  # Table 1's setting is the config's default
    independent = lambda a, b: a not in _reads(pipe, b) and b not in _reads(pipe, a)  # noqa: E731
    assert independent("train_baseline", "train_proposed-nobn") and independent(
        "train_baseline@4800", "eval_proposed_curtain_None"
    )


def _all_reads(pipe) -> dict[str, set[str]]:
    """``_reads`` of every step at once (the plan's order has every step after those it reads)."""
    names, reads = [n for n, _ in pipe.steps()], {}
    for i, n in enumerate(names):
        direct = pipe.needs.get(n, names[:i])
        reads[n] = set(direct).union(*(reads[m] for m in direct))
    return reads


def _plan(pipe, monkeypatch) -> tuple[dict[str, list[list[str]]], dict[str, tuple[str, list[int]]]]:
    """Every command each step of the plan would run (nothing runs: each command leaves the files a real one would
    leave: a run's last checkpoint, an evaluation's per-episode outcomes, all successes), and the set and episodes
    each run's checkpoint was chosen on."""
    import lerobot_lhi.policy.validate as validate
    from lerobot_lhi.experiments import classifier

    cmds, chosen = {}, {}

    def fake_run(step, cmd):
        cmds.setdefault(step, []).append(cmd)
        f = _flags(cmd)
        if "config_path" in f:  # LeRobot's resume: into the run that saved the checkpoint
            f["output_dir"] = str(Path(f["config_path"]).parents[3])
        if "output_dir" in f and "steps" in f:
            ckpt = Path(f["output_dir"]) / "checkpoints" / f"{int(f['steps']):06d}" / "pretrained_model"
            ckpt.mkdir(parents=True, exist_ok=True)
            (ckpt / "train_config.json").write_text("{}")
            shape = {"shape": [3, pipe.p.image_size, pipe.p.image_size]}
            (ckpt / "config.json").write_text(
                json.dumps({"input_features": {"observation.images.left": shape}})
            )
        elif "eval.n_episodes" in f:
            n, seed, out = int(f["eval.n_episodes"]), int(f["seed"]), Path(f["output_dir"])
            out.mkdir(parents=True, exist_ok=True)
            rows = [json.dumps({"seed": seed + i, "success": True}) for i in range(n)]
            (out / "outcomes.jsonl").write_text("\n".join(rows) + "\n")
            (out / "eval_info.json").write_text(
                json.dumps({"per_task": [{"metrics": {"successes": [1] * n}}]})
            )

    def fake_select(run_dir, root, repo, episodes, **kw):
        ckpt = sorted(Path(run_dir).glob("checkpoints/[0-9]*/pretrained_model"))[-1]
        (Path(run_dir) / "selected.json").write_text(json.dumps({"checkpoint": str(ckpt)}))
        chosen[Path(run_dir).name] = (Path(root).name, episodes)

    monkeypatch.setattr(pipe, "execute", fake_run)
    monkeypatch.setattr(training, "epoch_steps", lambda ws, dataset, episodes: 1)
    monkeypatch.setattr(validate, "select_best", fake_select)
    monkeypatch.setattr(classifier, "evaluate_classifiers", lambda *a, **kw: None)

    def fake_hg_set(*args):  # the HG-DAgger set's index as build_hg_set writes it: no segment
        args[-2].mkdir(parents=True)
        (args[-2] / "hg_set.json").write_text(
            json.dumps({"manual_episodes": pipe.p.manual_episodes, "segments": []})
        )

    monkeypatch.setattr(reproduce, "build_hg_set", fake_hg_set)
    for name, fn in pipe.steps():
        if name not in ("latency", "report"):
            fn()
    return cmds, chosen


def test_quick_plan_is_robusts_without_the_robustness_step(tmp_path, monkeypatch):
    """``robust`` is quick, step for step and command for command, plus CNN² + LSTM's other replicas and the
    robustness step; quick, micro and budget have none of it."""
    quick, robust = (
        Pipeline(ReproduceConfig(preset=p, output_dir=tmp_path / p)) for p in ("quick", "robust")
    )
    for preset in ("quick", "micro", "budget"):
        names = [n for n, _ in Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path / preset)).steps()]
        assert not [n for n in names if "rand" in n or n.startswith("robust")], preset
    q_cmds, _ = _plan(quick, monkeypatch)
    r_cmds, _ = _plan(robust, monkeypatch)
    strip = lambda cmds: [[a.replace(str(tmp_path / "robust"), "OUT") for a in c] for c in cmds]  # noqa: E731
    assert {s: strip(c) for s, c in r_cmds.items() if s in q_cmds} == {
        s: [[a.replace(str(tmp_path / "quick"), "OUT") for a in c] for c in cmds]
        for s, cmds in q_cmds.items()
    }
    names, q_names = [n for n, _ in robust.steps()], [n for n, _ in quick.steps()]
    assert [n for n in names if n in q_names] == q_names and {
        k: robust.needs[k] for k in quick.needs
    } == quick.needs
    added = {re.sub(r"_seed\d+$", "", n) for n in names if n not in q_names}
    assert all(
        "_rand" in n
        or n.startswith("robust")
        or n.startswith(("train_proposed+sub", "eval_val_proposed+sub", "eval_proposed+sub"))
        for n in added
    ), added


@pytest.mark.parametrize("preset", ["robust", "standard"])
def test_the_robustness_step_trains_each_model_again_on_the_same_seeds_randomized(
    tmp_path, preset, monkeypatch
):
    """The randomized sets: the nominal sets' commands on the same seeds with every factor randomized. Each twin:
    its nominal twin's command on them (budget, schedule, checkpoints, replica seed), its checkpoint chosen on the
    randomized set's own validation episodes, a stage-2 twin built on its stage-1 twin, its threshold swept as its
    nominal twin's is. Then every replica of both through the suite: nominal + each factor at levels 1 and 2."""
    from lerobot_lhi.contract import PERTURBATIONS

    p = PRESETS[preset]
    pipe = Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path))
    cmds, chosen = _plan(pipe, monkeypatch)
    assert p.robustness == PERTURBATIONS and p.robustness_levels == (1, 2)
    assert pipe.robust_models() == {
        "table1": ("baseline", "baseline_rand", "proposed", "proposed_rand"),
        "table3": ("proposed+sub", "proposed+sub_rand"),
    }

    out = str(tmp_path)

    def flags(cmd: list[str]) -> dict[str, str]:
        return {k: v.replace(out, "OUT") for k, v in _flags(cmd).items()}

    def twin(
        cmd: list[str],
    ) -> dict[str, str]:  # a nominal command's flags, every set and run named as its twin
        named = r"(manual_lab|lhi_lab|weak|proposed\+sub|proposed|baseline)(?=[/_\]]|$)"
        return {k: re.sub(named, r"\1_rand", v) for k, v in flags(cmd).items()}

    for data in ("manual_lab", "lhi_lab"):
        rec, nominal = flags(cmds[f"record_{data}_rand"][0]), cmds[f"record_{data}"][0]
        assert rec.pop("env.randomize") == ",".join(PERTURBATIONS) and rec == twin(nominal), data
        assert (rec["seed"], rec["episodes"]) == (_flags(nominal)["seed"], _flags(nominal)["episodes"])
    runs = [
        replica_name(m, r) for m in ("baseline", "proposed", "proposed+sub") for r in range(p.train_seeds)
    ]
    for run in [*runs, "proposed_to_1"]:  # the CNN² run's first epoch: the weak model
        twin_run = re.sub(r"^([a-z+]+)", r"\1_rand", run)
        assert [flags(c) for c in cmds[f"train_{twin_run}"]] == [twin(c) for c in cmds[f"train_{run}"]], run
        if run in chosen:
            data = "lhi_lab" if "+sub" in run else "manual_lab"
            assert chosen[twin_run] == (f"{data}_rand", chosen[run][1]), run  # the same held-out episodes
    assert flags(cmds["train_proposed+sub_rand_seed1"][0])["policy.path"].startswith(
        "OUT/train/proposed_rand_seed1/"
    )
    assert flags(cmds["record_lhi_lab_rand"][0])["policy.path"].startswith("OUT/train/weak_rand/")
    for r in range(p.train_seeds):
        for t in p.thresholds:
            key = replica_name(f"val_proposed+sub_curtain_{t}", r)
            twin_key = replica_name(f"val_proposed+sub_rand_curtain_{t}", r)
            assert flags(cmds[f"eval_{twin_key}"][0]) == twin(cmds[f"eval_{key}"][0]), key
    # the suite: every replica of every model and twin, the nominal scene and each factor × level, on Table 1's seeds
    cells = pipe.robust_cells()
    assert len(cells) == 6 * p.train_seeds * (1 + len(PERTURBATIONS) * 2)
    names, reads = [n for n, _ in pipe.steps()], _all_reads(pipe)
    for cell in cells:
        (cmd,) = cmds[cell.step]
        f = _flags(cmd)
        assert Path(cmd[0]).name == "lerobot-eval" and f["seed"] == "100000", cell
        assert f["eval.n_episodes"] == str(p.eval_episodes) and f["eval.batch_size"] == "1", cell
        assert f.get("env.perturbation") == cell.factor and f.get("env.perturbation_level", "0") == str(
            cell.level
        )
        assert (f["env.condition"], f["env.lighting"], f["env.start_noise"]) == ("lab", "curtain", "false")
        run = replica_name(cell.label, cell.replica)
        assert f["policy.path"] == str(pipe.checkpoint(run)) and f"train_{run}" in reads[cell.step]
        assert f["output_dir"] == str(
            tmp_path
            / "robustness"
            / cell.group
            / "eval"
            / cell.label
            / f"r{cell.replica}"
            / (cell.factor and f"{cell.factor}_{cell.level}" or "nominal")
        )
        if "+sub" in cell.label:  # Table 3's rule: its replica's own threshold, the trigger rule
            sweep = {f"eval_{e.key}" for e in pipe.sweep(cell.label, cell.replica)}
            assert len(sweep) == len(p.thresholds) and sweep <= reads[cell.step]
            assert f["policy.recovery_threshold"] == str(p.thresholds[0])  # every one succeeded: the lowest
            assert f["policy.trigger_min_frames"] == str(p.trigger_min_frames)
        else:
            assert "policy.recovery_threshold" not in f
        assert cell.step in reads[f"robustness_{cell.group}"]
    assert names.index("robustness_table3") < names.index("report")


@pytest.mark.parametrize("preset", list(PRESETS))
def test_evaluation_seeds_are_never_recording_or_validation_seeds(tmp_path, preset, monkeypatch):
    """Every recording (the randomized twins' too) on seeds below the validation seeds, every checkpoint and
    threshold chosen on recorded held-out episodes or validation seeds, every table and suite cell on the evaluation
    seeds alone."""
    from lerobot_lhi.experiments.plan import EVAL_SEED, VAL_SEED

    p = PRESETS[preset]
    cmds, _ = _plan(Pipeline(ReproduceConfig(preset=preset, output_dir=tmp_path)), monkeypatch)
    recorded, validation, evaluation = set(), set(), set()
    for step, runs in cmds.items():
        for cmd in runs:
            f = _flags(cmd)
            if step.startswith("record_"):
                recorded |= set(range(int(f["seed"]), int(f["seed"]) + int(f["episodes"])))
            elif "eval.n_episodes" in f:
                seeds = set(range(int(f["seed"]), int(f["seed"]) + int(f["eval.n_episodes"])))
                (validation if step.startswith("eval_val_") else evaluation).update(seeds)
    assert evaluation == set(range(EVAL_SEED, EVAL_SEED + p.eval_episodes))
    assert validation == (set(range(VAL_SEED, VAL_SEED + p.val_episodes)) if p.submodules else set())
    assert recorded and max(recorded) < EVAL_SEED and not recorded & (validation | evaluation)
