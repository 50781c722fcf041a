"""Policy benchmarks (CPU): inference latency per variant vs LeRobot ACT / Diffusion, training throughput, data
path, and the learning-rate measurement behind LHIConfig's defaults.

    .venv/bin/python benchmarks/bench_policy.py                 # latency + int8 + training + data path
    .venv/bin/python benchmarks/bench_policy.py --lr-sweep      # + the lr measurement (~3 min)
    .venv/bin/python benchmarks/bench_policy.py --only latency  # one section: latency | int8 | train | data | lr

Latency: one ``select_action`` (Algorithm 3 with all heads) at batch 1, one thread, the same inputs for every
model (two cameras at each --sizes resolution + a 3-D state, like the env), median of N calls, policy only and with the pre/post
processors. ACT/Diffusion get their default configs (no pretrained weights: same compute) and the pipeline's small
"peer" configs; for chunking policies both the closed-loop cost (a new chunk every step) and the amortised cost
(lerobot's action queue) are printed. Int8: the two extractors in fp32 against their convolutions quantised to int8
(static, torch.ao), at batch 1 on one thread.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from lerobot_lhi.lerobot_compat.hooks import clear_action_queue  # noqa: E402
from lerobot_lhi.policy.configuration_lhi import LEFT, LEFT_REF, RIGHT, RIGHT_REF, LHIConfig  # noqa: E402
from lerobot_lhi.policy.modeling_lhi import LHIPolicy  # noqa: E402

SIZE = 128  # per eye; --sizes runs the latency and training sections at each size
IMG = PolicyFeature(type=FeatureType.VISUAL, shape=(3, SIZE, SIZE))


def set_size(size: int) -> None:
    """Every section reads the image size from these module globals."""
    global SIZE, IMG
    SIZE, IMG = size, PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size))


STATE = PolicyFeature(type=FeatureType.STATE, shape=(3,))
ACT_F = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))}

VARIANTS = {
    # name: (LHIConfig kwargs) - stage decides whether the sub-modules run (Algorithm 3) at inference
    "baseline CNN (no sub-modules)": dict(extractor="cnn", stage="insertion"),
    "baseline CNN + frame clf (Alg. 3)": dict(extractor="cnn", classifier="frame", stage="recovery"),
    "CNN2 (no sub-modules)": dict(extractor="cnn2", stage="insertion"),
    "CNN2 + frame clf (Alg. 3)": dict(extractor="cnn2", classifier="frame", stage="recovery"),
    "CNN2 + LSTM5 (proposed, Alg. 3)": dict(
        extractor="cnn2", classifier="lstm", lstm_window=5, stage="recovery"
    ),
    "CNN2 + LSTM10 (Alg. 3)": dict(extractor="cnn2", classifier="lstm", lstm_window=10, stage="recovery"),
    "CNN2 + ref + LSTM10 (§4.6, Alg. 3)": dict(
        extractor="cnn2", classifier="lstm", lstm_window=10, use_reference_images=True, stage="recovery"
    ),
}


def lhi_config(**kw) -> LHIConfig:
    refs = kw.get("use_reference_images", False)
    inputs = {LEFT: IMG, RIGHT: IMG, "observation.state": STATE} | (
        {LEFT_REF: IMG, RIGHT_REF: IMG} if refs else {}
    )
    return LHIConfig(input_features=inputs, output_features=dict(ACT_F), device="cpu", **kw)


def stats_for(keys) -> dict:
    s = {
        k: {
            "mean": torch.zeros(3, 1, 1),
            "std": torch.ones(3, 1, 1),
            "min": torch.zeros(3, 1, 1),
            "max": torch.ones(3, 1, 1),
        }
        for k in keys
        if "images" in k
    }
    for k in ("observation.state", "action"):
        s[k] = {
            "mean": torch.zeros(3),
            "std": torch.ones(3),
            "min": -torch.ones(3) * 20,
            "max": torch.ones(3) * 20,
        }
    return s


def env_obs(refs=False, seed=0) -> dict:
    g = torch.Generator().manual_seed(seed)
    keys = [LEFT, RIGHT] + ([LEFT_REF, RIGHT_REF] if refs else [])
    o = {k: torch.rand(3, SIZE, SIZE, generator=g) for k in keys}
    o["observation.state"] = torch.randn(3, generator=g)
    return o


def _median_ms(fn, n: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000 * statistics.median(ts)


def _time_train_step(
    rows: dict, label: str, pol, opt, batch: dict, batch_size: int, n: int, amp: bool = False
) -> None:
    """Median time of one optimizer step (forward, backward, update) into ``rows[label]``, and print it."""

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            loss, _ = pol(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    ms = _median_ms(step, n, warmup=2)
    rows[label] = {"ms_per_step": ms, "samples_per_s": batch_size / ms * 1000}
    print(f"{label:62s} {ms:7.1f} ms/step  {batch_size / ms * 1000:7.0f} samples/s", flush=True)


def macs_per_step(policy, batch: dict) -> int:
    """Multiply-accumulates of the convolution / Linear / LSTM layers in one ``select_action`` at batch 1 (forward hooks):
    the arithmetic a control step cannot avoid, whatever the runtime."""
    total = [0]

    def hook(mod, inp, out):
        if isinstance(mod, torch.nn.modules.conv._ConvNd):
            total[0] += out.numel() * (mod.in_channels // mod.groups) * math.prod(mod.kernel_size)
        elif isinstance(mod, torch.nn.Linear):
            total[0] += out.numel() * mod.in_features
        elif isinstance(mod, torch.nn.LSTM):
            seq = inp[0].shape[1] if mod.batch_first else inp[0].shape[0]
            total[0] += seq * 4 * mod.hidden_size * (mod.input_size + mod.hidden_size) * mod.num_layers

    hooks = [
        m.register_forward_hook(hook)
        for m in policy.modules()
        if isinstance(m, (torch.nn.modules.conv._ConvNd, torch.nn.Linear, torch.nn.LSTM))
    ]
    policy.reset()
    with torch.no_grad():
        policy.select_action(batch)
    for h in hooks:
        h.remove()
    policy.reset()
    return total[0]


def sgemm_gflops(n: int = 1024, reps: int = 10) -> float:
    """What one thread of this CPU attains on the friendliest fp32 kernel there is (a square sgemm): the ceiling
    for any network's arithmetic here."""
    a, b = torch.rand(n, n), torch.rand(n, n)
    ms = _median_ms(lambda: a @ b, reps, warmup=2)
    return 2 * n**3 / ms / 1e6


def make_pre(cfg):
    from lerobot.policies.factory import make_pre_post_processors

    return make_pre_post_processors(cfg, dataset_stats=stats_for(cfg.input_features))[0]


def time_policy(policy, cfg, refs=False, n=50, closed_loop=True):
    """(policy-only ms, with processors ms) per control step at batch 1."""
    from lerobot.policies.factory import make_pre_post_processors

    policy.eval()
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats_for(cfg.input_features))
    obs = [env_obs(refs, s) for s in range(8)]
    batches = [pre(dict(o)) for o in obs]
    i = [0]

    def step_policy():
        b = batches[i[0] % len(batches)]
        i[0] += 1
        with torch.no_grad():
            if closed_loop and hasattr(policy, "predict_action_chunk") and not isinstance(policy, LHIPolicy):
                policy.predict_action_chunk(b)
            else:
                policy.select_action(b)

    def step_full():
        o = obs[i[0] % len(obs)]
        i[0] += 1
        with torch.no_grad():
            post(policy.select_action(pre(dict(o))))

    policy.reset()
    a = _median_ms(step_policy, n)
    policy.reset()
    b = _median_ms(step_full, n) if closed_loop is not None else float("nan")
    return a, b


def bench_latency(n: int, skip_diffusion_default: bool) -> dict:
    torch.set_num_threads(1)
    rows = {}
    peak = sgemm_gflops()
    print(
        f"one thread: {peak:.0f} GFLOP/s on a 1024² fp32 sgemm (the ceiling; 'floor' = 2 x MACs at that rate)",
        flush=True,
    )
    for name, kw in VARIANTS.items():
        torch.manual_seed(0)
        cfg = lhi_config(**kw)
        pol = LHIPolicy(cfg)
        if kw["stage"] == "recovery":  # make Algorithm 3 actually alternate (fire ~1 step in 4, k ~ 3)
            with torch.no_grad():
                pol.model.step_predictor.net[-1].bias.fill_(0.5)
        refs = kw.get("use_reference_images", False)
        macs = macs_per_step(pol, make_pre(cfg)(env_obs(refs)))
        a, b = time_policy(pol, cfg, refs, n)
        floor = 2 * macs / peak / 1e6
        rows[name] = {
            "policy_ms": a,
            "with_processors_ms": b,
            "params": sum(p.numel() for p in pol.parameters()),
            "gmacs": macs / 1e9,
            "achieved_gflops": 2 * macs / a / 1e6,
            "floor_ms": floor,
        }
        print(
            f"{name:40s} {a:7.2f} ms  (with processors {b:6.2f} ms)  params {rows[name]['params']:,}  "
            f"{macs / 1e9:.3f} GMAC: {2 * macs / a / 1e6:.0f} GFLOP/s achieved, floor {floor:.1f} ms",
            flush=True,
        )

    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    inputs = {LEFT: IMG, RIGHT: IMG, "observation.state": STATE}
    peers = {
        "LeRobot ACT default (ResNet18, chunk 100)": (
            ACTPolicy,
            ACTConfig(
                input_features=dict(inputs),
                output_features=dict(ACT_F),
                device="cpu",
                pretrained_backbone_weights=None,
            ),
        ),
        "LeRobot ACT pipeline peer (chunk 10, d128)": (
            ACTPolicy,
            ACTConfig(
                input_features=dict(inputs),
                output_features=dict(ACT_F),
                device="cpu",
                pretrained_backbone_weights=None,
                chunk_size=10,
                n_action_steps=1,
                dim_model=128,
                dim_feedforward=512,
                n_encoder_layers=2,
                n_decoder_layers=1,
            ),
        ),
        "LeRobot Diffusion pipeline peer (10 steps)": (
            DiffusionPolicy,
            DiffusionConfig(
                input_features=dict(inputs),
                output_features=dict(ACT_F),
                device="cpu",
                pretrained_backbone_weights=None,
                horizon=8,
                n_action_steps=4,
                n_obs_steps=2,
                num_inference_steps=10,
                crop_shape=(56, 56),
                down_dims=(64, 128),
                use_group_norm=False,
            ),
        ),
    }
    if not skip_diffusion_default:
        peers["LeRobot Diffusion default (100 DDPM steps)"] = (
            DiffusionPolicy,
            DiffusionConfig(
                input_features=dict(inputs),
                output_features=dict(ACT_F),
                device="cpu",
                pretrained_backbone_weights=None,
                crop_shape=(56, 56),
            ),
        )
    for name, (cls, cfg) in peers.items():
        torch.manual_seed(0)
        pol = cls(cfg)
        reps = 3 if "default (100" in name else n
        if isinstance(pol, DiffusionPolicy):
            # a new chunk needs n_obs_steps frames queued: time select_action with an emptied action queue
            b = make_pre(cfg)(env_obs())
            pol.eval()
            pol.reset()

            def chunk(pol=pol, b=b):
                with torch.no_grad():
                    clear_action_queue(pol)
                    pol.select_action(b)

            a = _median_ms(chunk, reps, warmup=1)
            amort = a / cfg.n_action_steps
        else:
            a, _ = time_policy(pol, cfg, n=reps, closed_loop=True)
            amort = a / cfg.n_action_steps
        rows[name] = {
            "policy_ms": a,
            "amortised_ms": amort,
            "n_action_steps": cfg.n_action_steps,
            "params": sum(p.numel() for p in pol.parameters()),
        }
        print(
            f"{name:40s} {a:7.2f} ms per new chunk (amortised over {cfg.n_action_steps} steps: {amort:.2f} ms)"
            f"  params {rows[name]['params']:,}",
            flush=True,
        )
    return rows


def _int8_extractor(model: torch.nn.Module, engine: str, calib: list) -> torch.nn.Module:
    """A copy of ``model`` with every conv (+ BN) + ReLU block fused and statically quantised to int8 (torch.ao eager
    mode: per-channel weights, activation ranges observed on ``calib``), quantising its input and dequantising its
    output so that the float glue between blocks (CNN²'s parallax difference, CM pooling, concatenation) is unchanged."""
    import copy

    import torch.ao.quantization as tq

    class Quantised(torch.nn.Module):
        def __init__(self, block):
            super().__init__()
            self.quant, self.block, self.dequant = tq.QuantStub(), block, tq.DeQuantStub()

        def forward(self, x):
            return self.dequant(self.block(self.quant(x)))

    torch.backends.quantized.engine = engine
    m = copy.deepcopy(model).eval()

    def wrap(mod):
        for name, child in mod.named_children():
            if (
                isinstance(child, torch.nn.Sequential)
                and len(child)
                and isinstance(child[0], torch.nn.Conv2d)
            ):
                if child[0].padding == "same":  # quantized conv takes explicit padding (odd kernels here)
                    child[0].padding = tuple(k // 2 for k in child[0].kernel_size)
                tq.fuse_modules(child, [[str(i) for i in range(len(child))]], inplace=True)
                q = Quantised(child)
                q.qconfig = tq.get_default_qconfig(engine)
                setattr(mod, name, q)
            else:
                wrap(child)

    wrap(m)
    tq.prepare(m, inplace=True)
    with torch.no_grad():
        for xl, xr in calib:
            m(xl, xr)
    return tq.convert(m, inplace=True)


def bench_int8(n: int) -> dict:
    """The extractors at batch 1 on one thread, fp32 against int8 static quantisation of their convolutions (the
    route to a lower inference floor than fp32's): ms per forward and the features' largest error relative to
    their largest value. Random weights and images: the arithmetic is the same as a trained model's."""
    import warnings

    from lerobot_lhi.policy.extractors import CNN2, BaselineCNN

    warnings.filterwarnings("ignore")  # torch.ao's deprecation notices, once per call
    torch.set_num_threads(1)
    rows = {}
    g = torch.Generator().manual_seed(0)
    calib = [
        (torch.rand(4, 3, SIZE, SIZE, generator=g), torch.rand(4, 3, SIZE, SIZE, generator=g))
        for _ in range(4)
    ]
    xl, xr = torch.rand(1, 3, SIZE, SIZE, generator=g), torch.rand(1, 3, SIZE, SIZE, generator=g)
    for name, cls in (("baseline CNN", BaselineCNN), ("CNN2", CNN2)):
        torch.manual_seed(0)
        model = cls(image_size=(SIZE, SIZE)).eval()
        with torch.no_grad():
            ref = model(xl, xr)
            row = {"fp32_ms": _median_ms(lambda m=model: m(xl, xr), n)}
            for engine in ("x86", "onednn"):
                if engine not in torch.backends.quantized.supported_engines:
                    continue
                q = _int8_extractor(model, engine, calib)
                row[f"int8_{engine}_ms"] = _median_ms(lambda q=q: q(xl, xr), n)
                row[f"int8_{engine}_rel_err"] = float((q(xl, xr) - ref).abs().max() / ref.abs().max())
        rows[name] = row
        print(
            f"{name:14s} extractor fp32 {row['fp32_ms']:6.2f} ms | "
            + " | ".join(
                f"int8 {e} {row[f'int8_{e}_ms']:6.2f} ms (max rel. error {row[f'int8_{e}_rel_err']:.3f})"
                for e in ("x86", "onednn")
                if f"int8_{e}_ms" in row
            ),
            flush=True,
        )
    return rows


def _train_batch(b, refs=False, t=None):
    g = torch.Generator().manual_seed(0)
    keys = [LEFT, RIGHT] + ([LEFT_REF, RIGHT_REF] if refs else [])
    shape = (b, 3, SIZE, SIZE) if t is None else (b, t, 3, SIZE, SIZE)
    batch = {k: torch.rand(*shape, generator=g) for k in keys}
    lab = (torch.rand(b, 1, generator=g) < 0.2).float()
    batch |= {
        "action": torch.randn(b, 3) * 10,
        "observation.intervention": lab if t is None else lab[:, None].expand(b, t, 1),
        "observation.recovery_steps": lab * 3,
        "index": torch.arange(b) + 10,
    }
    if t is not None:
        batch["observation.recovery_steps"] = batch["observation.recovery_steps"][:, None].expand(b, t, 1)
        batch[LEFT + "_is_pad"] = torch.zeros(b, t, dtype=torch.bool)
    return batch


THREADS = (1, 2)
PEER_BATCH = 16  # the pipeline's peer_batch_size


def peer_config(peer: str):
    """LeRobot's ACT / Diffusion exactly as ``lerobot-lhi reproduce`` trains them (its ``peer_policy_args``, parsed
    by draccus like lerobot-train does): the two eyes and the gripper position, as the pipeline gives them."""
    import draccus
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    from lerobot_lhi.experiments.peers import peer_policy_args

    args = [
        a.replace("--policy.", "--", 1)
        for a in peer_policy_args(peer, SIZE)
        if not a.startswith("--policy.type")
    ]
    cfg = draccus.parse({"act": ACTConfig, "diffusion": DiffusionConfig}[peer], args=args)
    cfg.output_features, cfg.device = dict(ACT_F), "cpu"
    return cfg


def _peer_batch(cfg, b: int) -> dict:
    """A normalised training batch of the shapes lerobot-train feeds the peer (observation and action windows)."""
    g = torch.Generator().manual_seed(0)
    diffusion = hasattr(cfg, "horizon")  # Diffusion stacks n_obs_steps frames; ACT reads one
    horizon = cfg.horizon if diffusion else cfg.chunk_size
    obs = (b, cfg.n_obs_steps) if diffusion else (b,)
    batch = {k: torch.rand(*obs, 3, SIZE, SIZE, generator=g) for k in cfg.image_features}
    return batch | {
        "observation.state": torch.randn(*obs, 3, generator=g),
        "action": torch.randn(b, horizon, 3, generator=g),
        "action_is_pad": torch.zeros(b, horizon, dtype=torch.bool),
    }


def bench_train_peers(n: int) -> dict:
    """One optimizer step of each peer at the pipeline's peer batch (samples/s comparable with ours at 32)."""
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    rows = {}
    for threads in THREADS:
        torch.set_num_threads(threads)
        for name, peer, cls in (
            ("LeRobot ACT pipeline peer", "act", ACTPolicy),
            ("LeRobot Diffusion pipeline peer", "diffusion", DiffusionPolicy),
        ):
            torch.manual_seed(0)
            cfg = peer_config(peer)
            pol = cls(cfg).train()
            opt = torch.optim.AdamW(pol.parameters(), lr=1e-4)
            _time_train_step(
                rows, f"{name}, fp32 [{threads} thr]", pol, opt, _peer_batch(cfg, PEER_BATCH), PEER_BATCH, n
            )
    torch.set_num_threads(1)
    return rows


def bench_train(batch_size: int, n: int) -> dict:
    rows = {}
    for threads in THREADS:
        torch.set_num_threads(threads)
        stage1 = [
            ("stage 1 baseline CNN", dict(extractor="cnn")),
            ("stage 1 CNN2", dict(extractor="cnn2")),
            ("stage 1 CNN2 + ref", dict(extractor="cnn2", use_reference_images=True)),
        ]
        for (name, kw), amp in [(v, a) for a in (False, True) for v in stage1]:
            name = name + (", bf16 autocast (use_amp)" if amp else ", fp32")
            torch.manual_seed(0)
            cfg = lhi_config(stage="insertion", **kw)
            pol = LHIPolicy(cfg).train()
            opt = cfg.get_optimizer_preset().build(pol.get_optim_params())
            batch = _train_batch(batch_size, kw.get("use_reference_images", False))

            _time_train_step(rows, f"{name} [{threads} thr]", pol, opt, batch, batch_size, n, amp)
        # stage 2: frozen extractor; cache (heads only) vs delta windows (extractor forward on B*T frames)
        for name, t in [
            ("stage 2 CNN2 + LSTM5, feature cache", None),
            ("stage 2 CNN2 + LSTM5, delta windows", 5),
        ]:
            torch.manual_seed(0)
            cfg = lhi_config(
                stage="recovery",
                extractor="cnn2",
                classifier="lstm",
                lstm_window=5,
                stage2_feature_cache=t is None,
                pos_weight=4.0,
            )
            pol = LHIPolicy(cfg).train()
            batch = _train_batch(batch_size, t=t)
            if t is None:
                pol.build_feature_cache(
                    batches=[
                        _train_batch(batch_size)
                        | {
                            "index": torch.arange(batch_size + 20),
                            "episode_index": torch.zeros(batch_size + 20, dtype=torch.long),
                            "observation.intervention": torch.zeros(batch_size + 20, 1),
                            LEFT: torch.rand(batch_size + 20, 3, SIZE, SIZE),
                            RIGHT: torch.rand(batch_size + 20, 3, SIZE, SIZE),
                        }
                    ]
                )
                pol._cache_checked = True
            opt = cfg.get_optimizer_preset().build(pol.get_optim_params())

            _time_train_step(rows, f"{name} [{threads} thr]", pol, opt, batch, batch_size, n)
    torch.set_num_threads(1)
    return rows


def bench_data(n_items: int) -> dict:
    """Items/s of LeRobotDataset reads (one item = both cameras) on a synthetic 64x64 image dataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from policy_fixtures import make_dataset

    torch.set_num_threads(1)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        make_dataset(Path(tmp) / "ds", n_episodes=6, ep_len=50, lhi=True)
        for name, win in [("single frame", None), ("5-frame window", 5), ("10-frame window", 10)]:
            dt = None
            if win:
                ds0 = LeRobotDataset("local/lhi_test", root=Path(tmp) / "ds")
                dt = {
                    k: [i / ds0.fps for i in range(1 - win, 1)]
                    for k in ds0.meta.features
                    if k.startswith("observation.")
                }
            ds = LeRobotDataset("local/lhi_test", root=Path(tmp) / "ds", delta_timestamps=dt)
            idx = np.random.default_rng(0).permutation(len(ds))[:n_items]
            ds[int(idx[0])]
            t = time.perf_counter()
            for i in idx:
                ds[int(i)]
            r = len(idx) / (time.perf_counter() - t)
            rows[name] = r
            print(f"LeRobotDataset read, {name:16s} {r:7.0f} items/s", flush=True)
    return rows


def bench_e2e(steps: int, batch_size: int) -> dict:
    """Real lerobot-train runs (num_workers=0) on a synthetic 64x64 image dataset with 4 cameras (stereo + no-wire
    references, as recorded by default): stage 1 CNN2, then stage 2 LSTM5 (feature cache) and LSTM5 with delta
    windows. Prints lerobot's own smp/s / updt_s / data_s of the last log line and the wall time."""
    import subprocess

    from policy_fixtures import make_dataset

    rows = {}
    train = str(Path(sys.executable).parent / "lerobot-train")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_dataset(tmp / "ds", n_episodes=10, ep_len=40, lhi=True, reference_images=True)
        common = [
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--num_workers=0",
            "--dataset.video_backend=pyav",
            "--dataset.repo_id=local/lhi_test",
            f"--dataset.root={tmp / 'ds'}",
            f"--batch_size={batch_size}",
            f"--log_freq={steps}",
            f"--steps={steps}",
            "--wandb.enable=false",
        ]
        s1 = tmp / "s1" / "checkpoints" / "last" / "pretrained_model"
        runs = [
            ("stage 1 CNN2", ["--policy.type=lhi", "--policy.stage=insertion", f"--output_dir={tmp / 's1'}"]),
            (
                "stage 1 CNN2 + ref",
                ["--policy.type=lhi", "--policy.use_reference_images=true", f"--output_dir={tmp / 's1r'}"],
            ),
            (
                "stage 2 LSTM5, feature cache",
                [f"--policy.path={s1}", "--policy.stage=recovery", f"--output_dir={tmp / 's2'}"],
            ),
            (
                "stage 2 LSTM5, delta windows",
                [
                    f"--policy.path={s1}",
                    "--policy.stage=recovery",
                    "--policy.stage2_feature_cache=false",
                    f"--steps={max(2, steps // 5)}",
                    f"--log_freq={max(2, steps // 5)}",
                    f"--output_dir={tmp / 's2d'}",
                ],
            ),
        ]
        for name, args in runs:
            t = time.perf_counter()
            r = subprocess.run([train, *common, *args], capture_output=True, text=True)
            wall = time.perf_counter() - t
            line = [ln for ln in (r.stdout + r.stderr).splitlines() if " smp/s:" in ln]
            kv = {x.split(":")[0]: x.split(":")[1] for x in line[-1].split() if ":" in x} if line else {}
            rows[name] = {"wall_s": wall, **{k: kv.get(k) for k in ("smp/s", "updt_s", "data_s")}}
            print(
                f"lerobot-train {name:30s} smp/s {kv.get('smp/s')}  updt_s {kv.get('updt_s')}  data_s "
                f"{kv.get('data_s')}  wall {wall:.0f} s (rc {r.returncode})",
                flush=True,
            )
    return rows


def _learnable_set(n: int, seed: int):
    """In-memory frames of the fixture's scene (square position -> action; a recovery class in one region)."""
    from policy_fixtures import _render

    rng = np.random.default_rng(seed)
    pos = rng.uniform(-12, 12, (n, 3)).astype(np.float32)
    left = np.stack([_render(p, SIZE, 2 + p[0] / 4, rng) for p in pos])
    right = np.stack([_render(p, SIZE, -2 - p[0] / 4, rng) for p in pos])
    to_t = lambda a: torch.from_numpy(a).permute(0, 3, 1, 2).float() / 255  # noqa: E731
    action = np.clip(np.stack([10 - pos[:, 0], -pos[:, 1], -pos[:, 2]], 1), -20, 20).astype(np.float32)
    rec = (pos[:, 1] > 6).astype(np.float32)  # "outside the hole": pull back
    action[rec > 0] = [-10, 0, 0]
    k = np.where(rec > 0, np.round(3 + pos[:, 2] / 4).clip(1, 8), 0).astype(np.float32)
    return {
        LEFT: to_t(left),
        RIGHT: to_t(right),
        "action": torch.from_numpy(action),
        "observation.intervention": torch.from_numpy(rec)[:, None],
        "observation.recovery_steps": torch.from_numpy(k)[:, None],
    }


def bench_lr(steps1: int, steps2: int, batch_size: int) -> dict:
    """Held-out loss after a fixed budget of Adam steps for several lrs (stage 1: CNN2 + insertion RMSE; stage 2:
    frame classifier + recovery + step heads on the frozen stage-1 extractor)."""
    torch.set_num_threads(int(os.environ.get("BENCH_THREADS", "2")))
    train, val = _learnable_set(1600, 0), _learnable_set(400, 1)
    sel = lambda d, i: {k: v[i] for k, v in d.items()}  # noqa: E731
    out = {"stage1": {}, "stage2": {}}
    best_state, best = None, 1e9
    for lr in (1e-5, 1e-4, 3e-4, 1e-3, 3e-3):
        torch.manual_seed(0)
        cfg = lhi_config(stage="insertion", extractor="cnn2", optimizer_lr=lr)
        pol = LHIPolicy(cfg).train()
        opt = cfg.get_optimizer_preset().build(pol.get_optim_params())
        g = torch.Generator().manual_seed(0)
        t0 = time.perf_counter()
        for _ in range(steps1):
            loss, _ = pol(sel(train, torch.randint(0, 1600, (batch_size,), generator=g)))
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(pol.parameters(), cfg.optimizer_grad_clip_norm)
            opt.step()
        pol.eval()
        with torch.no_grad():
            v = float(pol(val)[0]) * cfg.v_max
        out["stage1"][lr] = v
        print(
            f"lr sweep stage 1 (CNN2, {steps1} steps x {batch_size}): lr {lr:.0e}  val RMSE {v:6.2f} mm/s "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
        if v < best:
            best, best_state = v, pol.state_dict()
    for lr in (1e-5, 1e-4, 3e-4, 1e-3, 3e-3):
        torch.manual_seed(0)
        cfg = lhi_config(
            stage="recovery",
            extractor="cnn2",
            classifier="frame",
            optimizer_lr_recovery=lr,
            pos_weight=float(
                (1 - train["observation.intervention"].mean()) / train["observation.intervention"].mean()
            ),
        )
        pol = LHIPolicy(cfg)
        pol.load_state_dict(best_state)
        pol.train()
        opt = cfg.get_optimizer_preset().build(pol.get_optim_params())
        g = torch.Generator().manual_seed(0)
        for _ in range(steps2):
            loss, _ = pol(sel(train, torch.randint(0, 1600, (batch_size,), generator=g)))
            opt.zero_grad()
            loss.backward()
            opt.step()
        pol.eval()
        with torch.no_grad():
            loss, info = pol(val)
        out["stage2"][lr] = {"val_loss": float(loss), "acc": info["acc"]}
        print(
            f"lr sweep stage 2 (frame clf, {steps2} steps x {batch_size}): lr {lr:.0e}  val loss {float(loss):.3f}"
            f"  acc {info['acc']:.3f}",
            flush=True,
        )
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=["latency", "int8", "train", "data", "e2e", "lr"], default=None)
    ap.add_argument("--lr-sweep", action="store_true")
    ap.add_argument("--n", type=int, default=50, help="timed calls per latency measurement")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument(
        "--with-diffusion-default",
        action="store_true",
        help="also time LeRobot Diffusion's default config (~100 s per chunk on this CPU)",
    )
    ap.add_argument("--lr-steps", type=int, nargs=2, default=[150, 300])
    ap.add_argument("--json", type=str, default=None, help="write the results here")
    ap.add_argument(
        "--threads", type=int, nargs="+", default=[1, 2], help="thread counts for the training bench"
    )
    ap.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=[64, 96, 128],
        help="images per eye (px) for the latency and training sections",
    )
    a = ap.parse_args()
    print(
        f"torch {torch.__version__}, {os.cpu_count()} cpus, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
        f"load {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    res = {}
    global THREADS
    THREADS = tuple(a.threads)
    for size in a.sizes:
        set_size(size)
        print(f"\n=== {size}x{size} per eye ===", flush=True)
        if a.only in (None, "latency"):
            res.setdefault("latency", {})[size] = bench_latency(a.n, not a.with_diffusion_default)
        if a.only in (None, "int8"):
            res.setdefault("int8", {})[size] = bench_int8(a.n)
        if a.only in (None, "train"):
            res.setdefault("train", {})[size] = bench_train(a.batch_size, max(5, a.n // 5))
            res["train"][size] |= bench_train_peers(max(3, a.n // 10))
    if a.only in (None, "data"):
        res["data"] = bench_data(200)
    if a.only in (None, "e2e"):
        res["e2e"] = bench_e2e(30, a.batch_size)
    if a.only == "lr" or a.lr_sweep:
        res["lr"] = bench_lr(*a.lr_steps, a.batch_size)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2, default=str))


if __name__ == "__main__":
    main()
