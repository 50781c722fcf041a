"""Data-parallel training: two CPU processes (gloo) train the LHI policy like one process with the whole batch.

* one DDP step in two spawned processes: the loss on each process and the averaged gradient equal one process's on
  the whole batch, and the stage-2 feature table encoded in two shares equals the one built in full;
* (slow) the real ``accelerate launch --multi_gpu --num_processes=2 lerobot-train`` (``--policy.device=cpu`` makes
  LeRobot's Accelerator a CPU/gloo one), stage 1 then stage 2 from its checkpoint: the logged loss curve and the
  saved weights match a one-process run with twice the batch, and only rank 0 writes the output directory.

``accelerate launch --cpu --num_processes=2`` is NOT a two-process run: accelerate's ``--cpu`` takes its simple
launcher (one process) unless an MPI hostfile is given; the test checks the log's "Effective batch size: 4 x 2".
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

sys.path.insert(0, str(Path(__file__).parent))
from policy_fixtures import make_dataset  # noqa: E402
from test_policy_train import COMMON, REPO, TRAIN, _env  # noqa: E402

ACCELERATE = Path(sys.executable).with_name("accelerate")
INTERVENTION = "observation.intervention"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------- one DDP step, in-process
def _policy(meta):
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_lhi.policy.configuration_lhi import LHIConfig
    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    feats = dataset_to_policy_features(meta.features)
    cfg = LHIConfig(
        stage="recovery",
        classifier="lstm",
        lstm_window=3,
        pos_weight=3.0,
        use_amp=False,
        device="cpu",
        input_features={k: v for k, v in feats.items() if k.startswith("observation.")},
        output_features={"action": feats["action"]},
    )
    torch.manual_seed(0)
    return LHIPolicy(cfg, dataset_meta=meta).train()


def _batch(root: Path) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/lhi_test", root=root)
    # both episodes; recovery frames (c = 1) in one half only
    items = [ds[i] for i in (4, 6, 7, 15, 0, 2, 11, 16)]
    return {k: torch.stack([it[k] for it in items]) for k in items[0] if torch.is_tensor(items[0][k])}


def _step(policy, batch, model=None) -> tuple[float, dict, tuple]:
    """One training step's loss, gradients and feature table; ``model``: the policy's DDP wrapper."""
    loss, _ = (model or policy)(batch)
    loss.backward()
    grads = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    t = policy._table
    return loss.item(), grads, (t.feats, t.episode, t.label)


def _rank(rank: int, root: str, port: int, out: str) -> None:
    import torch.distributed as dist
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    try:
        policy = _policy(LeRobotDatasetMetadata("local/lhi_test", root=root))
        ddp = torch.nn.parallel.DistributedDataParallel(policy, find_unused_parameters=True)
        half = {k: v[rank * 4 : rank * 4 + 4] for k, v in _batch(Path(root)).items()}
        torch.save(_step(policy, half, ddp), Path(out) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


# the parent's only other Python thread is tqdm's idle monitor; Arrow re-creates its pool in a forked child
@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded, use of fork:DeprecationWarning")
def test_two_process_step_equals_one_process_on_the_whole_batch(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    torch.set_num_threads(1)
    ds = make_dataset(tmp_path / "lhi", n_episodes=2, ep_len=9, image_size=48, lhi=True, seed=3)
    batch = _batch(ds.root)
    # the shard without recovery frames would get no recovery gradient of its own, the other a doubled one
    assert batch[INTERVENTION][:4].sum() == 0 and 0 < batch[INTERVENTION][4:].sum() < 4
    loss, grads, table = _step(_policy(ds.meta), batch)

    # fork: the children inherit the imported modules (spawn re-imports LeRobot in each, ~3x the test's time)
    torch.multiprocessing.start_processes(
        _rank, args=(str(ds.root), _free_port(), str(tmp_path)), nprocs=2, start_method="fork"
    )
    for rank in range(2):
        r_loss, r_grads, r_table = torch.load(tmp_path / f"rank{rank}.pt")
        assert r_loss == pytest.approx(loss, abs=1e-6)  # the global batch's loss, not the shard's
        assert r_grads.keys() == grads.keys()
        for name, g in grads.items():
            assert torch.allclose(r_grads[name], g, atol=1e-6, rtol=1e-4), name
        # two shares gathered = built in full
        assert all(torch.equal(a, b) for a, b in zip(r_table, table, strict=True))


# ---------------------------------------------------------------- the real accelerate launcher
def _train(tmp: Path, procs: int, *args: str) -> str:
    if procs == 1:
        cmd = [TRAIN]
    else:
        cmd = [
            str(ACCELERATE),
            "launch",
            "--multi_gpu",
            f"--num_processes={procs}",
            "--num_machines=1",
            "--mixed_precision=no",
            "--dynamo_backend=no",
            f"--main_process_port={_free_port()}",
            TRAIN,
        ]
    r = subprocess.run(
        [*cmd, *COMMON, *args], capture_output=True, text=True, env=_env(tmp), cwd=REPO, timeout=300
    )
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    assert f"Effective batch size: {8 // procs} x {procs} = 8" in out, out[-4000:]
    return out


def _losses(out: str) -> list[float]:
    return [float(ln.split(" loss:")[1].split()[0]) for ln in out.splitlines() if " loss:" in ln]


def _files(run: Path) -> set[str]:
    return {str(p.relative_to(run)) for p in run.rglob("*")}


@pytest.mark.slow  # ~50 s: four lerobot-train runs, two of them through the launcher
@pytest.mark.skipif(
    not ACCELERATE.exists(),
    reason=f"accelerate is not installed ({ACCELERATE} missing): pip install 'lerobot[training]'",
)
def test_accelerate_launch_two_processes_trains_both_stages_like_one(tmp_path):
    """Stage 1 and stage 2 (LSTM classifier, feature table), 4 steps each, 2 x batch 4 vs 1 x batch 8. float32
    (``use_amp=false``): bf16 autocast adds its own noise between batch shapes (measured up to 0.008 here), while
    in float32 the two runs differ only by summation order. The printed loss has 3 decimals, hence 2e-3."""
    manual = make_dataset(tmp_path / "manual", n_episodes=3, ep_len=8, image_size=48, seed=0).root
    lhi = make_dataset(tmp_path / "lhi", n_episodes=4, ep_len=10, image_size=48, lhi=True, seed=1).root
    common = ["--steps=4", "--seed=1", "--policy.use_amp=false"]
    runs = {}
    for procs in (1, 2):
        s1, s2 = tmp_path / f"s1_{procs}p", tmp_path / f"s2_{procs}p"
        out1 = _train(
            tmp_path,
            procs,
            "--policy.type=lhi",
            "--policy.stage=insertion",
            f"--dataset.root={manual}",
            f"--batch_size={8 // procs}",
            f"--output_dir={s1}",
            *common,
        )
        ck1 = s1 / "checkpoints" / "last" / "pretrained_model"
        out2 = _train(
            tmp_path,
            procs,
            f"--policy.path={ck1}",
            "--policy.stage=recovery",
            "--policy.classifier=lstm",
            f"--dataset.root={lhi}",
            f"--batch_size={8 // procs}",
            f"--output_dir={s2}",
            *common,
        )
        runs[procs] = (out1, out2, s1, s2)
    assert "feature cache: 40 frames (encoded over 2 processes)" in runs[2][1]
    for stage in (0, 1):
        one, two = _losses(runs[1][stage]), _losses(runs[2][stage])
        assert len(one) == len(two) == 4
        assert max(abs(a - b) for a, b in zip(one, two, strict=True)) <= 2e-3, (stage, one, two)
        run1, run2 = runs[1][2 + stage], runs[2][2 + stage]
        assert _files(run2) == _files(run1)  # rank 1 wrote nothing of its own
        w1, w2 = (
            load_file(r / "checkpoints" / "last" / "pretrained_model" / "model.safetensors")
            for r in (run1, run2)
        )
        assert all(torch.allclose(w1[k], w2[k], atol=1e-4) for k in w1)
