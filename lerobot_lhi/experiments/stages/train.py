"""The train stage: one ``lerobot-train`` process per run, resumed where a kill left it, a weak model kept as a
branch of the CNN² run, and the HG-DAgger peers' episodes."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

from lerobot_lhi.experiments.peers import peer_policy_args
from lerobot_lhi.experiments.plan import HG_SET, HG_SUFFIX
from lerobot_lhi.experiments.stages import validate
from lerobot_lhi.experiments.stages.workspace import Workspace


def run(
    ws: Workspace,
    name: str,
    dataset: str,
    episodes: list[int],
    steps: int,
    policy: list[str],
    val_episodes: list[int] | None = None,
    batch_size: int | None = None,
    branch: tuple[str, Callable[[], int]] | None = None,
    replica: int = 0,
) -> None:
    """One lerobot-train run; with ``val_episodes``, the checkpoint with the smallest validation loss is kept.

    ``branch=(name, at)``: the run's weights after ``at()`` steps (read when the step runs) are also kept as the
    training run ``name`` (`run_branch`, run first if it has not): the run stops there, that checkpoint is copied
    to ``train/<name>``, and the run resumes to ``steps``. LeRobot's resume is sample-exact (the data order is a
    function of seed and epoch, the optimizer, scheduler and RNG states are restored) and our schedule's horizon is
    pinned at ``steps`` (``lhi_schedule``), so both are the runs they would have been on their own (tested) and the
    run keeps the checkpoints of an unbroken one. With ``at() >= steps`` ``name`` is a run of its own and this one
    trains unbroken. ``replica``: the training seed is the run's seed + replica."""
    out = ws.out / "train" / name
    at = branch[1]() if branch else None
    if branch and at < steps:
        kept = out / "checkpoints" / f"{at:06d}"
        if not (kept / "pretrained_model" / "train_config.json").exists():
            run_branch(ws, name, dataset, episodes, steps, policy, branch, batch_size)
        for later in (c for c in (out / "checkpoints").iterdir() if c.name.isdigit() and int(c.name) > at):
            shutil.rmtree(later)  # an interrupted resume: LeRobot's resume starts from `kept` again
        ws.execute(f"train_{name}", _resume_cmd(ws, kept, steps))
        # not one of the unbroken run's checkpoints: only the kept copy stays
        if at % save_freq(ws, steps):
            shutil.rmtree(kept)
    elif not _finished(out, steps):  # a finished run whose scoring failed is only scored again
        # an interrupted run: LeRobot's resume goes on from its last save
        if last := _last_checkpoint(out):
            ws.execute(f"train_{name}", _resume_cmd(ws, last, steps))
        else:
            if out.exists():
                # killed before its first save: lerobot-train refuses an existing output_dir
                shutil.rmtree(out)
            ws.execute(
                f"train_{name}",
                _train_cmd(ws, name, dataset, episodes, steps, steps, policy, batch_size, replica),
            )
    if val_episodes:
        validate.select_checkpoint(ws, out, dataset, val_episodes)


def run_branch(
    ws: Workspace,
    name: str,
    dataset: str,
    episodes: list[int],
    steps: int,
    policy: list[str],
    branch: tuple[str, Callable[[], int]],
    batch_size: int | None = None,
) -> None:
    """The first ``at()`` steps of the run ``name`` (``run``'s ``branch``), kept as the run ``branch[0]``; with
    ``at() >= steps``, ``branch[0]`` trains as a run of its own for ``at()`` steps."""
    kept_as, at = branch[0], branch[1]()
    if at >= steps:
        return run(ws, kept_as, dataset, episodes, at, policy, batch_size=batch_size)
    out = ws.out / "train" / name
    if out.exists():
        shutil.rmtree(out)
    ws.execute(
        f"train_{name}_to_{at}", _train_cmd(ws, name, dataset, episodes, at, steps, policy, batch_size)
    )
    kept, dest = out / "checkpoints" / f"{at:06d}", ws.out / "train" / kept_as / "checkpoints"
    if dest.parent.exists():
        shutil.rmtree(dest.parent)
    dest.mkdir(parents=True)
    shutil.copytree(kept, dest / kept.name)
    (dest / "last").symlink_to(kept.name)


def _complete(ckpt: Path) -> bool:
    """lerobot-train finished saving this checkpoint (its training state is written after the weights)."""
    return (ckpt / "training_state" / "training_step.json").exists()


def _finished(out: Path, steps: int) -> bool:
    """lerobot-train saved the run's last checkpoint."""
    return _complete(out / "checkpoints" / f"{steps:06d}")


def _last_checkpoint(out: Path) -> Path | None:
    """The run's latest complete checkpoint; a later one a kill cut short (no training state yet) is removed,
    since LeRobot's resume would refuse or overwrite it."""
    ckpts = sorted(
        (c for c in (out / "checkpoints").glob("[0-9]*") if c.name.isdigit()), key=lambda c: int(c.name)
    )
    while ckpts and not _complete(ckpts[-1]):
        shutil.rmtree(ckpts.pop())
    return ckpts[-1] if ckpts else None


def _resume_cmd(ws: Workspace, ckpt: Path, steps: int) -> list[str]:
    """LeRobot's resume of the run that saved ``ckpt``, on to ``steps``: its data order, optimizer and RNG states
    are restored from ``ckpt``."""
    return [
        str(ws.bin / "lerobot-train"),
        "--resume=true",
        f"--steps={steps}",
        f"--config_path={ckpt / 'pretrained_model' / 'train_config.json'}",
    ]


def save_freq(ws: Workspace, steps: int) -> int:
    return max(1, steps // max(1, ws.p.checkpoints))


def _train_cmd(
    ws: Workspace,
    name: str,
    dataset: str,
    episodes: list[int],
    stop: int,
    steps: int,
    policy: list[str],
    batch_size: int | None,
    replica: int = 0,
) -> list[str]:
    """lerobot-train for a run of ``steps`` steps, stopped after ``stop``: checkpoint and log frequencies are
    the whole run's, so a stopped run resumes into the unbroken one."""
    return [
        str(ws.bin / "lerobot-train"),
        *policy,
        f"--dataset.repo_id=local/lhi_{dataset}",
        f"--dataset.root={ws.dataset(dataset)}",
        f"--dataset.episodes={json.dumps(episodes)}",
        "--dataset.video_backend=pyav",
        "--dataset.use_imagenet_stats=false",
        f"--output_dir={ws.out / 'train' / name}",
        f"--job_name={name}",
        f"--steps={stop}",
        f"--batch_size={batch_size or ws.p.batch_size}",
        f"--save_freq={save_freq(ws, steps)}",
        f"--log_freq={max(1, steps // 10)}",
        f"--num_workers={ws.cfg.num_workers}",
        f"--seed={ws.cfg.seed + replica}",
        f"--policy.device={ws.cfg.device}",
        "--policy.push_to_hub=false",
        "--wandb.enable=false",
    ]


def epoch_steps(ws: Workspace, dataset: str, episodes: list[int]) -> int:
    """Optimizer steps in one epoch over ``episodes`` of a recorded set (read when the step runs)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(f"local/lhi_{dataset}", root=ws.dataset(dataset))
    lengths = meta.episodes["length"]
    return max(1, int(sum(lengths[i] for i in episodes)) // ws.p.batch_size)


def hg_args(
    ws: Workspace, m_train: list[int], m_val: list[int], l_train: list[int], l_val: list[int], peer: str
) -> tuple[list[int], int, list[str], list[int]]:
    """A HG-DAgger peer's ``run`` arguments (read when the step runs): training episodes, steps, policy,
    validation episodes. Its episodes are the manual split, then the intervention segments of the LHI training
    (or validation) episodes; the LHI test split is never used."""
    info = json.loads((ws.dataset(HG_SET) / "hg_set.json").read_text())
    n, segs = info["manual_episodes"], info["segments"]
    pick = lambda eps: [n + i for i, s in enumerate(segs) if s["episode"] in eps]  # noqa: E731
    return (
        m_train + pick(l_train),
        ws.p.peer_steps,
        peer_policy_args(peer.removesuffix(HG_SUFFIX), ws.p.image_size, ws.p.peer_steps),
        m_val + pick(l_val),
    )
