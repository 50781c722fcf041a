"""`lerobot-lhi reproduce`: the paper's Section 4 in the bundled sim, with LeRobot's own commands.

record manual set → stage 1 (baseline CNN, CNN², CNN² + no-wire images) → weak model (one epoch) → LHI set →
stage 2 (one-frame vs LSTM classifier) → LeRobot ACT and Diffusion on the same data → evaluation of every variant
on held-out seeds under every lighting → Tables 1-4, Fig. 13, plots.

Training runs `lerobot-train` as a command (one process per run, like a user would); evaluation calls
`lerobot-eval`'s own entry point in this process (its start-up would otherwise dominate the quick preset).
Every finished step leaves a marker under ``<output_dir>/done/``: rerunning the command skips it.
"""

import json
import logging
import os
import platform
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import draccus
from tqdm import tqdm

from lerobot_lhi.experiments import report

log = logging.getLogger(__name__)

TABLE4 = report.TABLE4_LIGHTING
EVAL_SEED = 100_000  # evaluation seeds start here; recording seeds start at the preset's seed (far below)


@dataclass
class Preset:
    """Sizes of one reproduction. Episode counts are per set; steps are optimizer steps at batch_size."""

    manual_episodes: int
    lhi_episodes: int
    image_size: int
    stage1_steps: int
    stage2_steps: int
    peer_steps: int
    eval_episodes: int
    batch_size: int = 32
    peer_batch_size: int = 16  # ACT / Diffusion run a ResNet-18 per camera: 4-6x our per-sample cost on a CPU
    thresholds: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8)
    table4_threshold: float = 0.5  # §4.6 used 0.5
    peers: tuple[str, ...] = ("act", "diffusion")
    peer_lightings: tuple[str, ...] = ("curtain", *TABLE4)
    checkpoints: int = 3  # checkpoints kept per run; the one with the smallest validation loss is evaluated
    videos: int = 2  # rollout videos kept per evaluated variant


PRESETS: dict[str, Preset] = {
    # the default suite's end-to-end run: every step, a handful of everything
    "micro": Preset(manual_episodes=4, lhi_episodes=4, image_size=48, stage1_steps=4, stage2_steps=4, peer_steps=2,
                    eval_episodes=1, batch_size=4, peer_batch_size=4, thresholds=(0.5, 0.7), peers=("act",),
                    peer_lightings=("curtain",),
                    checkpoints=2, videos=1),
    # ≤ 20 min on a 2-core CPU machine
    "quick": Preset(manual_episodes=80, lhi_episodes=40, image_size=64, stage1_steps=500, stage2_steps=300,
                    peer_steps=250, eval_episodes=10),
    # the paper's scale (§4.2-4.6: 600 manual + 300 LHI insertions, 36 trials per condition, 50 epochs), for a GPU
    "paper": Preset(manual_episodes=600, lhi_episodes=300, image_size=128, stage1_steps=60_000, stage2_steps=25_000,
                    peer_steps=60_000, eval_episodes=36, peer_batch_size=32, checkpoints=10, videos=4),
}


@dataclass(frozen=True)
class Variant:
    """One of the paper's models: which extractor, classifier and inputs, and which stage-1 run it builds on."""

    name: str
    extractor: str  # "cnn" (the baseline's 6-layer CNN) | "cnn2"
    reference_images: bool = False
    classifier: str | None = None  # None: no sub-modules (stage 1 only) | "frame" | "lstm"
    lstm_window: int = 5
    base: str | None = None  # the stage-1 variant a stage-2 variant starts from

    def policy_args(self) -> list[str]:
        args = [f"--policy.extractor={self.extractor}", f"--policy.use_reference_images={str(self.reference_images).lower()}"]
        if self.classifier:
            args += [f"--policy.classifier={self.classifier}", f"--policy.lstm_window={self.lstm_window}"]
        return args


STAGE1 = (Variant("baseline", "cnn"), Variant("proposed", "cnn2"), Variant("proposed+ref", "cnn2", reference_images=True))
STAGE2 = (
    Variant("baseline+sub", "cnn", classifier="frame", base="baseline"),
    Variant("proposed+sub", "cnn2", classifier="lstm", lstm_window=5, base="proposed"),
    # §4.6: sequence length 10 with the no-wire images
    Variant("proposed+ref+sub", "cnn2", reference_images=True, classifier="lstm", lstm_window=10, base="proposed+ref"),
)
WEAK = Variant("weak", "cnn2")


@dataclass
class ReproduceConfig:
    preset: str = "quick"
    output_dir: Path = Path("outputs/reproduce")
    seed: int = 0
    device: str = "cpu"
    # Lighting the demonstrations are recorded under. "mixed" draws a preset per episode, so one manual and one LHI
    # set serve every table (the paper recorded Table 4's data again without curtains; we say so in results.md).
    record_lighting: str = "mixed"
    # dataloader workers for lerobot-train (0 = main process; fastest on 2 cores with image storage)
    num_workers: int = 0

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"--preset={self.preset!r} is not one of {sorted(PRESETS)}")


class Pipeline:
    def __init__(self, cfg: ReproduceConfig, preset: Preset | None = None):
        self.cfg = cfg
        self.p = preset or PRESETS[cfg.preset]
        self.out = Path(cfg.output_dir).resolve()
        for sub in ("data", "train", "eval", "logs", "done"):
            (self.out / sub).mkdir(parents=True, exist_ok=True)
        self.bin = Path(sys.executable).parent

    # ---------------------------------------------------------------- plumbing
    def _done(self, step: str) -> Path:
        return self.out / "done" / step.replace("/", "_")

    def _run(self, step: str, cmd: list[str]) -> None:
        """Run one command, its output to logs/<step>.log; raise with the log's tail when it fails."""
        log_path = self.out / "logs" / f"{step}.log"
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        with open(log_path, "w") as f:
            f.write(" ".join(cmd) + "\n\n")
            f.flush()
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
        if rc:
            tail = "".join(log_path.read_text().splitlines(keepends=True)[-25:])
            raise RuntimeError(f"step {step!r} failed (exit {rc}); log {log_path}:\n{tail}")

    def dataset(self, name: str) -> Path:
        return self.out / "data" / name

    def checkpoint(self, run: str) -> Path:
        """The evaluated checkpoint of a training run (the best by validation loss, see `select`)."""
        chosen = self.out / "train" / run / "selected.json"
        if chosen.exists():
            return Path(json.loads(chosen.read_text())["checkpoint"])
        return self.out / "train" / run / "checkpoints" / "last" / "pretrained_model"

    def split(self, n: int, val_frac: float, test_frac: float = 0.0) -> tuple[list[int], list[int], list[int]]:
        """Held-out episodes: the last ones are test, the ones before them validation (recording is seeded per episode)."""
        n_test = max(1 if test_frac else 0, round(n * test_frac))
        n_val = max(1, round(n * val_frac))
        if n - n_test - n_val < 1:
            raise ValueError(f"{n} episodes cannot be split into train/val/test")
        idx = list(range(n))
        return idx[: n - n_val - n_test], idx[n - n_val - n_test: n - n_test], idx[n - n_test:]

    # ---------------------------------------------------------------- steps
    def record(self, mode: str, episodes: int, seed: int, policy_path: Path | None = None) -> None:
        cmd = [str(self.bin / "lerobot-lhi"), "record", f"--mode={mode}", f"--episodes={episodes}", f"--seed={seed}",
               f"--dataset.repo_id=local/lhi_{mode}", f"--dataset.root={self.dataset(mode)}",
               f"--env.image_size={self.p.image_size}", f"--env.lighting={self.cfg.record_lighting}",
               # PNG frames in parquet: ~10x faster to read back than video, and reading is what bounds training here
               "--dataset.storage=image"]
        if policy_path is not None:
            cmd += [f"--policy.path={policy_path}", f"--policy.device={self.cfg.device}"]
        if self.dataset(mode).exists():  # a killed earlier try: its finished episodes stay, LeRobot appends
            shutil.rmtree(self.dataset(mode))
        self._run(f"record_{mode}", cmd)

    def train(self, run: str, dataset: str, episodes: list[int], steps: int, policy: list[str],
              val_episodes: list[int] | None = None, batch_size: int | None = None) -> None:
        """One lerobot-train run; with ``val_episodes``, the checkpoint with the smallest validation loss is kept."""
        out = self.out / "train" / run
        if out.exists():
            shutil.rmtree(out)  # an interrupted run: lerobot-train refuses an existing output_dir without --resume
        save_freq = max(1, steps // max(1, self.p.checkpoints))
        cmd = [str(self.bin / "lerobot-train"), *policy,
               f"--dataset.repo_id=local/lhi_{dataset}", f"--dataset.root={self.dataset(dataset)}",
               f"--dataset.episodes={json.dumps(episodes)}", "--dataset.video_backend=pyav",
               "--dataset.use_imagenet_stats=false",
               f"--output_dir={out}", f"--job_name={run}", f"--steps={steps}", f"--batch_size={batch_size or self.p.batch_size}",
               f"--save_freq={save_freq}", f"--log_freq={max(1, steps // 10)}", f"--num_workers={self.cfg.num_workers}",
               f"--seed={self.cfg.seed}", f"--policy.device={self.cfg.device}", "--policy.push_to_hub=false",
               "--wandb.enable=false"]
        self._run(f"train_{run}", cmd)
        if val_episodes:
            from lerobot_lhi.policy.validate import select_best

            select_best(out, self.dataset(dataset), f"local/lhi_{dataset}", val_episodes, device=self.cfg.device)

    def steps(self) -> list[tuple[str, Callable]]:
        p, cfg = self.p, self.cfg
        m_train, m_val, _ = self.split(p.manual_episodes, 0.1)
        l_train, l_val, l_test = self.split(p.lhi_episodes, 0.1, 0.1)
        stage1 = lambda v: ["--policy.type=lhi", "--policy.stage=insertion", *v.policy_args()]  # noqa: E731
        steps: list[tuple[str, Callable]] = [("record_manual", lambda: self.record("manual", p.manual_episodes, cfg.seed))]
        for v in STAGE1:
            steps.append((f"train_{v.name}", lambda v=v: self.train(v.name, "manual", m_train, p.stage1_steps, stage1(v), m_val)))
        # the weak model: the extractor and insertion module after one epoch on the manual set (§3.4)
        steps.append(("train_weak", lambda: self.train("weak", "manual", m_train, self._epoch_steps("manual", m_train),
                                                       stage1(WEAK))))
        steps.append(("record_lhi", lambda: self.record("lhi", p.lhi_episodes, cfg.seed + 50_000,
                                                        policy_path=self.checkpoint("weak"))))
        for v in STAGE2:
            steps.append((f"train_{v.name}", lambda v=v: self.train(
                v.name, "lhi", l_train, p.stage2_steps,
                [f"--policy.path={self.checkpoint(v.base)}", "--policy.stage=recovery", *v.policy_args()], l_val)))
        for peer in p.peers:
            steps.append((f"train_{peer}", lambda peer=peer: self.train(
                peer, "manual", m_train, p.peer_steps, peer_policy_args(peer, p.image_size), batch_size=p.peer_batch_size)))
        steps.append(("classifier", lambda: self.classifier_accuracy(l_test)))
        for name, lighting, thr in self.evaluations():
            steps.append((f"eval_{name}_{lighting}_{thr}", lambda n=name, li=lighting, t=thr: self.evaluate(n, li, t)))
        steps.append(("report", self.report))
        return steps

    def _epoch_steps(self, dataset: str, episodes: list[int]) -> int:
        """Optimizer steps in one epoch over ``episodes`` of a recorded set (read when the step runs)."""
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(f"local/lhi_{dataset}", root=self.dataset(dataset))
        lengths = meta.episodes["length"]
        return max(1, int(sum(lengths[i] for i in episodes)) // self.p.batch_size)

    def evaluations(self) -> list[tuple[str, str, float | None]]:
        """Every (variant, lighting, threshold) the tables need."""
        p = self.p
        runs = [(v, "curtain", None) for v in ("baseline", "proposed")]
        runs += [(v, "curtain", t) for v in ("baseline+sub", "proposed+sub") for t in p.thresholds]
        runs += [(v, light, None) for v in ("proposed", "proposed+ref") for light in TABLE4]
        runs += [("proposed+ref+sub", light, p.table4_threshold) for light in TABLE4]
        runs += [(peer, light, None) for peer in p.peers for light in p.peer_lightings]
        return runs

    def evaluate(self, name: str, lighting: str, threshold: float | None) -> None:
        from lerobot.scripts import lerobot_eval

        out = self.out / "eval" / f"{name}_{lighting}_{threshold}"
        if out.exists():
            shutil.rmtree(out)
        outcomes = out / "outcomes.jsonl"
        args = [f"--policy.path={self.checkpoint(name)}", f"--policy.device={self.cfg.device}",
                "--env.type=wire_insertion", f"--env.lighting={lighting}", f"--env.image_size={self.p.image_size}",
                f"--env.outcome_log={outcomes}", "--env.start_noise=false",  # Algorithm 3 starts at p_home
                f"--eval.n_episodes={self.p.eval_episodes}", "--eval.batch_size=1",
                f"--seed={EVAL_SEED}", f"--output_dir={out}"]
        if threshold is not None:
            args.append(f"--policy.recovery_threshold={threshold}")
        argv, sys.argv = sys.argv, ["lerobot-eval", *args]
        try:
            lerobot_eval.eval_main()
        finally:
            sys.argv = argv

    def classifier_accuracy(self, test_episodes: list[int]) -> None:
        from lerobot_lhi.experiments.classifier import evaluate_classifiers

        evaluate_classifiers(
            {"baseline": self.checkpoint("baseline+sub"), "proposed": self.checkpoint("proposed+sub")},
            dataset_root=self.dataset("lhi"), repo_id="local/lhi_lhi", episodes=test_episodes,
            out_path=self.out / "classifier.json", device=self.cfg.device,
        )

    def collect(self) -> list[report.EvalResult]:
        results = []
        for name, lighting, thr in self.evaluations():
            out = self.out / "eval" / f"{name}_{lighting}_{thr}"
            info = json.loads((out / "eval_info.json").read_text())
            per_ep = info["per_task"][0]["metrics"] if "per_task" in info and info["per_task"] else None
            successes = [bool(s) for s in (per_ep["successes"] if per_ep else [])]
            outcomes = [json.loads(line) for line in (out / "outcomes.jsonl").read_text().splitlines() if line.strip()]
            outcomes = outcomes[-len(successes):] if successes else outcomes
            results.append(report.EvalResult(
                name, lighting, successes, thr,
                failures=[o.get("failure") for o in outcomes], pullbacks=[int(o.get("pullbacks", 0)) for o in outcomes]))
        return results

    def report(self) -> None:
        results = self.collect()
        clf_path = self.out / "classifier.json"
        clf = json.loads(clf_path.read_text()) if clf_path.exists() else {}
        tables = report.build_tables(results, clf.get("accuracy"), peers=self.p.peers)
        header = (f"# lerobot-lhi reproduction — preset `{self.cfg.preset}`\n\n"
                  f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC on {platform.node()} "
                  f"({os.cpu_count()} CPUs, {platform.machine()}, device {self.cfg.device}). "
                  f"Preset: {json.dumps(asdict(self.p))}.\n\n"
                  "Simulation, not the paper's real robot: the paper's numbers are printed beside ours for orientation. "
                  f"Demonstrations were recorded under `{self.cfg.record_lighting}` lighting and serve every table "
                  "(the paper re-recorded Table 4's data without curtains). Table 3 reports the best of the threshold "
                  f"sweep {list(self.p.thresholds)} per variant, as the paper did; Table 4 uses {self.p.table4_threshold} "
                  "as §4.6 did. Every success rate is k/n with a 95 % Wilson interval; evaluation seeds "
                  f"{EVAL_SEED}…{EVAL_SEED + self.p.eval_episodes - 1} are never used for recording.\n")
        report.write_results(tables, results, self.out, header)
        report.plot_success(tables, self.out / "success.png")
        if clf.get("trace"):
            t = clf["trace"]
            report.plot_fig13(t["labels"], t["probabilities"], self.out / "fig13.png", t.get("episode_starts"))
        self._keep_videos()

    def _keep_videos(self) -> None:
        dest = self.out / "videos"
        dest.mkdir(exist_ok=True)
        for name in (*[v.name for v in STAGE1 + STAGE2], *self.p.peers):
            found = sorted((self.out / "eval").glob(f"{name}_curtain_*/videos/**/*.mp4"))[: self.p.videos]
            for i, src in enumerate(found):
                shutil.copy(src, dest / f"{name}_curtain_{i}.mp4")

    def run(self) -> Path:
        steps = self.steps()
        todo = [(n, f) for n, f in steps if not self._done(n).exists()]
        log.info("%d of %d steps to do (%s)", len(todo), len(steps), self.out)
        bar = tqdm(total=len(steps), initial=len(steps) - len(todo), desc="reproduce", unit="step")
        for name, fn in todo:
            bar.set_postfix_str(name)
            t0 = time.time()
            fn()
            self._done(name).write_text(json.dumps({"seconds": round(time.time() - t0, 1)}))
            bar.update()
        bar.close()
        timing = {n: json.loads(self._done(n).read_text())["seconds"] for n, _ in steps}
        (self.out / "timing.json").write_text(json.dumps(timing, indent=2))
        print(f"results: {self.out / 'results.md'}")
        return self.out / "results.md"


def peer_policy_args(peer: str, image_size: int) -> list[str]:
    """LeRobot's ACT and Diffusion, sized for 64² stereo on a CPU; no pretrained weights (nothing downloads).

    Both see the same four cameras as the no-wire variant. Their learning rates are raised to 1e-4 (ACT's default
    1e-5 is for long runs at its own data scale; our runs are a few hundred steps).
    """
    if peer == "act":
        return ["--policy.type=act", "--policy.pretrained_backbone_weights=null", "--policy.chunk_size=10",
                "--policy.n_action_steps=1", "--policy.dim_model=128", "--policy.dim_feedforward=512",
                "--policy.n_encoder_layers=2", "--policy.n_decoder_layers=1",
                "--policy.optimizer_lr=1e-4", "--policy.optimizer_lr_backbone=1e-4"]
    if peer == "diffusion":
        crop = max(8, image_size - image_size // 8)
        horizon, n_action, n_obs = 8, 4, 1
        return ["--policy.type=diffusion", "--policy.pretrained_backbone_weights=null", f"--policy.horizon={horizon}",
                f"--policy.n_action_steps={n_action}", f"--policy.n_obs_steps={n_obs}",
                f"--policy.drop_n_last_frames={horizon - n_action - n_obs + 1}", "--policy.num_inference_steps=10",
                f"--policy.crop_shape=[{crop},{crop}]", "--policy.down_dims=[64,128]",
                "--policy.use_separate_rgb_encoder_per_camera=false"]
    raise ValueError(f"unknown peer policy {peer!r}: expected 'act' or 'diffusion'")


@draccus.wrap()
def main(cfg: ReproduceConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    Pipeline(cfg).run()


if __name__ == "__main__":
    main()
