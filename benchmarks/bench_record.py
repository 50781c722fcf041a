"""Recording throughput end to end (scene + operator [+ weak policy] + LeRobotDataset writer), frames/s.

    .venv/bin/python benchmarks/bench_record.py [--episodes 10] [--image_size 128] [--repeats 1]

Rows: the scene + operator alone (no writer: the ceiling), then manual and LHI recording with video (streaming
AV1) and image (PNG in parquet) storage. Two cameras (left/right, no reference images) at --image_size.
LHI uses a tiny untrained ACT (what the tests use) as the weak model, episodes capped at 100 steps.
Wall frames/s and CPU-s per frame (process time; this machine is shared, so the CPU figure is the steadier one).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SVT_LOG", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' weak model (act_fixtures)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--image_size", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--modes", default="manual,lhi")
    ap.add_argument(
        "--reference_images", action="store_true", help="also record left_ref/right_ref (4 cameras)"
    )
    ap.add_argument("--read", action="store_true", help="also time reading each recorded set back (items/s)")
    ap.add_argument(
        "--storages",
        default="video,video:h264,video:h264:fs,image",
        help="comma list: video[:<vcodec>] (streaming) | image[:t<image_writer_threads>], "
        "':fs' = --dataset.fast_image_stats=true",
    )
    args = ap.parse_args()

    import logging

    import torch

    torch.set_num_threads(1)
    logging.disable(logging.WARNING)
    import datasets

    datasets.disable_progress_bars()

    from act_fixtures import save_untrained_act

    from lerobot_lhi.recording import features as F
    from lerobot_lhi.recording.episode import record_episode
    from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, PolicyOptions, RecordConfig, record
    from lerobot_lhi.recording.sources import EnvSource

    tmp = Path(tempfile.mkdtemp(prefix="bench_record_"))
    size = args.image_size
    refs = args.reference_images
    env_opts = lambda: EnvOptions(image_size=size, reference_images=refs, max_episode_steps=100)  # noqa: E731
    rows = []

    def timed(fn):
        w0, c0 = time.perf_counter(), time.process_time()
        frames = fn()
        return frames, time.perf_counter() - w0, time.process_time() - c0

    # the weak model's stats come from a small manual set
    seed_set = tmp / "stats_set"
    record(
        RecordConfig(
            mode="manual",
            episodes=2,
            progress=False,
            env=env_opts(),
            dataset=DatasetOptions(repo_id="local/bench_stats", root=str(seed_set), storage="image"),
        )
    )
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    act = save_untrained_act(
        tmp / "act", size, stats=LeRobotDatasetMetadata("local/bench_stats", root=seed_set).stats
    )
    cams = F.camera_names(refs)
    reads = {}

    for mode in args.modes.split(","):
        # ceiling: the same episodes without a writer
        cfg = RecordConfig(mode=mode, env=env_opts(), policy=PolicyOptions(path=str(act)))
        source, algorithm = EnvSource(cfg), cfg.algorithm(cfg)
        algorithm.load(source)
        op = source.open()
        run = lambda source=source, op=op, algorithm=algorithm: sum(  # noqa: E731
            record_episode(source, op, algorithm, None, s).frames for s in range(args.episodes)
        )
        res = [timed(run) for _ in range(args.repeats)]
        source.close()
        rows.append((mode, "none (scene+operator only)", res, None))
        for spec in args.storages.split(","):
            storage, *opts = spec.split(":")
            fast = "fs" in opts
            opts = [o for o in opts if o != "fs"]
            opt = opts[0] if opts else ""
            vcodec = opt if storage == "video" and opt else None
            threads = int(opt[1:]) if storage == "image" and opt.startswith("t") else 0
            res = []
            for r in range(args.repeats):
                root = tmp / f"{mode}_{spec.replace(':', '_')}_{r}"
                cfg = RecordConfig(
                    mode=mode,
                    episodes=args.episodes,
                    progress=False,
                    env=env_opts(),
                    policy=PolicyOptions(path=str(act) if mode == "lhi" else None),
                    dataset=DatasetOptions(
                        repo_id=f"local/bench_{mode}",
                        root=str(root),
                        storage=storage,
                        vcodec=vcodec,
                        image_writer_threads=threads,
                        fast_image_stats=fast,
                    ),
                )
                summ = record(cfg)  # its wall/CPU span: the episode loop + final flush, set-up excluded
                res.append((summ.frames, summ.wall_s, summ.cpu_s))
                if args.read and r == 0:
                    from lerobot.datasets.lerobot_dataset import LeRobotDataset

                    ds = LeRobotDataset(f"local/bench_{mode}", root=root, video_backend="pyav")
                    n = min(300, len(ds))
                    ds[0]
                    w0 = time.perf_counter()
                    for i in range(n):
                        ds[i]
                    reads[(mode, spec)] = n / (time.perf_counter() - w0)
                shutil.rmtree(root, ignore_errors=True)
            label = (
                f"video (streaming {vcodec or 'AV1'})"
                if storage == "video"
                else f"image (PNG in parquet{f', {threads} threads' if threads else ''})"
            )
            label += ", fast stats" if fast else ""
            rows.append((mode, label, res, reads.get((mode, spec))))

    ncam = len(cams)
    print(
        f"\nrecording throughput, {ncam} {size}x{size} cameras, {args.episodes} episodes x {args.repeats} repeats "
        f"(LHI: untrained tiny ACT weak model, episodes capped at 100 steps)"
    )
    print(
        f"{'mode':<7} {'storage':<36} {'frames':>6} {'frames/s (wall)':>16} {'CPU ms/frame':>13}"
        + (f" {'read items/s':>13}" if args.read else "")
    )
    for mode, label, res, rd in rows:
        frames = res[0][0]
        fps = statistics.median(f / w for f, w, c in res)
        cpu = statistics.median(1e3 * c / f for f, w, c in res)
        print(
            f"{mode:<7} {label:<36} {frames:>6} {fps:>16.0f} {cpu:>13.2f}"
            + ((f" {rd:>13.0f}" if rd else f" {'':>13}") if args.read else "")
        )
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
