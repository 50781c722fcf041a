"""Probe: no harm to what a user already has. Runs each case in a temporary folder and prints held / fell short.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 python benchmarks/probe_no_harm.py [--only=NAME,...] [--keep]

The cases (one process: the commands run in-process through ``lerobot_lhi.cli.main``, as their console scripts do):

- ``resume_not_a_dataset`` / ``resume_only_lookalikes``: ``record --resume=true`` on a folder holding
  ``images/cat.png``, ``tmp_old/x.txt``, ``report.tmp``, ``docs/notes.tmp`` (and ``README.txt``): one line, exit 2,
  every file as it was;
- ``resume_keeps_user_files``: the same files beside a dataset, with a killed recording's temporaries: the resume
  appends, the user's files stay byte for byte, the temporaries go;
- ``sigterm_exit_code`` / ``sigint_exit_code``: a recording stopped by the signal exits 143 / 130;
- ``reproduce_done_marker``: a recording step that saved fewer episodes than asked gets no ``done/`` marker;
- ``enospc_saving`` / ``enospc_recording``: the disk (a 3 MiB tmpfs; skipped where none can be mounted) fills up
  as the first episode is saved (the data parquet's write fails first) or while it is recorded (the streaming video
  encoder's thread fails first), under the default storage: one line naming that file, no ``--resume`` advice on a
  new root, and the same command then works;
- ``live_recorder_first_episode``: a second recorder beside a live one still in its first episode is told the root
  is in use, never to ``rm -r`` it;
- ``dangling_symlink``: a root that is a dangling symlink is named as such;
- ``checkpoint_*``: a checkpoint whose ``config.json`` lacks ``extractor``, has an invalid value, names an unknown
  type, is an ACT config beside our weights, or whose ``model.safetensors`` is truncated: one line naming the file
  under ``record --mode=lhi``;
- ``eval_*``: the same checkpoints under LeRobot's ``lerobot-eval`` (its own process): the traceback's last line is
  our message naming the file and the field (the ACT config beside our weights is LeRobot's ACT path, where no code
  of ours runs: expected to fall short);
- ``sim_robot_fps`` / ``sim_robot_episodes``: LeRobot's ``lerobot-record`` on ``lhi_sim_wire``: the default
  ``--dataset.fps`` (30) is refused with one line before anything is written; one sim episode is one dataset
  episode.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

USER_FILES = {
    "images/cat.png": b"\x89PNG not a frame",
    "tmp_old/x.txt": b"old",
    "report.tmp": b"a report",
    "docs/notes.tmp": b"notes",
    "README.txt": b"read me",
}
SMALL = ["--progress=false", "--env.image_size=32", "--env.max_episode_steps=8"]


def snapshot(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def fill(root: Path, files: dict[str, bytes]) -> None:
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)


def cli(*argv: str) -> tuple[int, str]:
    """``lerobot-lhi ARGV`` in this process: (exit status, what it printed to stderr)."""
    from lerobot_lhi.cli import main

    err = io.StringIO()
    code = 0
    with contextlib.redirect_stderr(err):
        try:
            main(list(argv))
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return code, err.getvalue()


def error_line(err: str, prog: str = "record") -> str | None:
    lines = [x for x in err.splitlines() if x.startswith(f"lerobot-lhi {prog}: error: ")]
    return lines[0] if len(lines) == 1 and "Traceback" not in err else None


def episodes(root: Path) -> int:
    try:
        return json.loads((root / "meta" / "info.json").read_text())["total_episodes"]
    except (OSError, ValueError, KeyError):
        return -1


# ------------------------------------------------------------------------------------------------------ the cases
def resume_not_a_dataset(tmp: Path, files=USER_FILES) -> str | None:
    root = tmp / "folder"
    fill(root, files)
    before = snapshot(root)
    code, err = cli(
        "record", "--mode=manual", "--episodes=1", *SMALL, f"--dataset.root={root}", "--resume=true"
    )
    line = error_line(err)
    if code != 2 or line is None:
        return f"exit {code}, not one error line: {err[-300:]!r}"
    if snapshot(root) != before:
        return f"the folder changed: {sorted(set(before) ^ set(snapshot(root)))}"
    return None


def resume_only_lookalikes(tmp: Path) -> str | None:
    return resume_not_a_dataset(tmp, {k: v for k, v in USER_FILES.items() if k != "README.txt"})


def resume_keeps_user_files(tmp: Path) -> str | None:
    root = tmp / "ds"
    code, err = cli(
        "record", "--mode=manual", "--episodes=1", *SMALL, "--dataset.storage=image", f"--dataset.root={root}"
    )
    if code:
        return f"the first recording failed (exit {code}): {err[-300:]!r}"
    fill(root, USER_FILES)
    ours = {
        "images/observation.images.left/episode-000001/frame-000000.png": b"x",
        "tmpab12_xyz/observation.images.right_streaming.mp4": b"x",
        "data/chunk-000/file-001.parquet.tmp": b"x",
    }
    fill(root, ours)
    code, err = cli(
        "record", "--mode=manual", "--episodes=1", *SMALL, f"--dataset.root={root}", "--resume=true"
    )
    after = snapshot(root)
    if code or episodes(root) != 2:
        return f"the resume failed (exit {code}, {episodes(root)} episodes): {err[-300:]!r}"
    lost = [k for k, v in USER_FILES.items() if after.get(k) != v]
    left = [k for k in ours if k in after]
    return f"user files lost: {lost}; temporaries left: {left}" if lost or left else None


def _stopped_by(tmp: Path, sig: int) -> str | None:
    root = tmp / "ds"

    def send() -> None:
        deadline = time.time() + 600
        while time.time() < deadline and episodes(root) < 1:
            time.sleep(0.05)
        os.kill(os.getpid(), sig)

    threading.Thread(target=send, daemon=True).start()
    code, err = cli(
        "record",
        "--mode=manual",
        "--episodes=500",
        *SMALL,
        "--dataset.storage=image",
        f"--dataset.root={root}",
    )
    want = 128 + sig
    return None if code == want else f"exit {code}, expected {want}: {err[-300:]!r}"


def sigterm_exit_code(tmp: Path) -> str | None:
    return _stopped_by(tmp, signal.SIGTERM)


def sigint_exit_code(tmp: Path) -> str | None:
    return _stopped_by(tmp, signal.SIGINT)


def reproduce_done_marker(tmp: Path) -> str | None:
    from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig

    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=str(tmp / "rep")))

    def interrupted_recording(step, cmd):  # it exited 0 but saved 1 episode
        meta = pipe.dataset("manual_lab") / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        (meta / "info.json").write_text(json.dumps({"total_episodes": 1}))

    pipe.execute = interrupted_recording
    with contextlib.suppress(RuntimeError):
        pipe.schedule(
            [("record_manual_lab", dict(pipe.steps())["record_manual_lab"])], on_finish=lambda r: None
        )
    return "done/record_manual_lab was written" if pipe.marker("record_manual_lab").exists() else None


def _enospc(tmp: Path, when: str) -> str | None:
    """The default storage on a 3 MiB tmpfs that fills up ``when`` the first episode is "saving" (the data
    parquet's write fails first) or "recording" (the streaming encoder's thread fails first)."""
    import re

    mnt = tmp / "disk"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if r.returncode:
        return f"skipped: cannot mount a tmpfs ({r.stderr.strip()})"
    from lerobot_lhi.recording import writer as W

    real_save, real_add = W.DatasetRecorder.save_episode, W.DatasetRecorder.add_frame
    filler, root = mnt / "filler", mnt / "ds"

    def fill() -> None:
        st = os.statvfs(mnt)
        filler.write_bytes(b"x" * (st.f_bavail * st.f_frsize - 4096))

    def fill_then_save(self):  # the disk fills up once the journal is written
        lerobots = self.ds.save_episode

        def fill_then_finish():
            fill()
            return lerobots()

        self.ds.save_episode = fill_then_finish
        return real_save(self)

    def fill_then_add(self, frame):  # the disk fills up under the encoders, mid-episode
        buf = self.ds.writer.episode_buffer
        if buf and buf["size"] == 2:
            fill()
        return real_add(self, frame)

    named = {
        "saving": r"/data/chunk-000/file-000\.parquet\.tmp",
        "recording": r"/tmp\w+/observation\.images\.\w+\.mp4",
    }
    argv = ("record", "--mode=manual", "--episodes=1", "--progress=false", "--env.image_size=32",
            "--env.max_episode_steps=12", f"--dataset.root={root}")  # fmt: skip
    try:
        if when == "saving":
            W.DatasetRecorder.save_episode = fill_then_save
        else:
            W.DatasetRecorder.add_frame = fill_then_add
        code, err = cli(*argv)
        W.DatasetRecorder.save_episode, W.DatasetRecorder.add_frame = real_save, real_add
        line = error_line(err)
        if code != 2 or line is None:
            return f"exit {code}, not one error line: {err[-400:]!r}"
        if not re.search(re.escape(str(root)) + named[when], line) or "--resume" in line:
            return f"the line does not name the file, or suggests --resume on a new root: {line}"
        filler.unlink()
        code, err = cli(*argv)
        return (
            None
            if code == 0 and episodes(root) == 1
            else f"the fix did not work (exit {code}): {err[-300:]!r}"
        )
    finally:
        W.DatasetRecorder.save_episode, W.DatasetRecorder.add_frame = real_save, real_add
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def enospc_saving(tmp: Path) -> str | None:
    return _enospc(tmp, "saving")


def enospc_recording(tmp: Path) -> str | None:
    return _enospc(tmp, "recording")


def live_recorder_first_episode(tmp: Path) -> str | None:
    from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record

    root = tmp / "ds"
    first = RecordConfig(mode="manual", episodes=2, progress=False, env=EnvOptions(image_size=32),
                         dataset=DatasetOptions(repo_id="local/probe", root=str(root), storage="image"))  # fmt: skip
    done: list = []
    live = threading.Thread(target=lambda: done.append(record(first)), daemon=True)
    live.start()
    deadline = time.time() + 600
    while time.time() < deadline and not (root / "meta" / "lhi_recording.json").exists():
        time.sleep(0.05)
    if episodes(root) != 0:
        live.join()
        return "skipped: the live recorder was past its first episode already"
    code, err = cli("record", "--mode=manual", "--episodes=1", *SMALL, f"--dataset.root={root}")
    live.join()
    line = error_line(err) or ""
    if code != 2 or "in use by another recording" not in line or "rm -r" in line:
        return f"exit {code}: {line or err[-300:]!r}"
    return None if done and done[0].dataset_episodes == 2 else "the live recorder did not finish its episodes"


def dangling_symlink(tmp: Path) -> str | None:
    root = tmp / "link"
    root.symlink_to(tmp / "gone")
    code, err = cli("record", "--mode=manual", "--episodes=1", *SMALL, f"--dataset.root={root}")
    line = error_line(err) or ""
    return (
        None
        if code == 2 and "symlink" in line and "EEXIST" not in line
        else f"exit {code}: {line or err[-300:]!r}"
    )


def _checkpoint(tmp: Path) -> Path:
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_lhi.policy.configuration_lhi import LEFT, RIGHT, LHIConfig
    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, 48, 48))
    cfg = LHIConfig(input_features={LEFT: img, RIGHT: img}, device="cpu",
                    output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))})  # fmt: skip
    LHIPolicy(cfg).save_pretrained(tmp / "ckpt")
    return tmp / "ckpt"


def _checkpoint_case(tmp: Path, edit, must_name: str = "") -> str | None:
    ck = _checkpoint(tmp)
    edit(ck)
    code, err = cli("record", "--mode=lhi", "--episodes=1", "--progress=false", "--env.image_size=48",
                    f"--policy.path={ck}", f"--dataset.root={tmp / 'ds'}")  # fmt: skip
    line = error_line(err) or ""
    if code != 2 or str(ck) not in line:
        return f"exit {code}, not one line naming the checkpoint: {line or err[-400:]!r}"
    if "--policy." in line.replace("--policy.path", ""):
        return f"names a flag the user did not pass: {line}"
    return None if must_name in line else f"does not say {must_name!r}: {line}"


def _edit_config(**changes):
    def edit(ck: Path) -> None:
        cfg = json.loads((ck / "config.json").read_text())
        for k, v in changes.items():
            if v is None:
                cfg.pop(k)
            else:
                cfg[k] = v
        (ck / "config.json").write_text(json.dumps(cfg))

    return edit


def checkpoint_missing_field(tmp: Path) -> str | None:
    return _checkpoint_case(tmp, _edit_config(extractor=None))


def checkpoint_invalid_value(tmp: Path) -> str | None:
    return _checkpoint_case(tmp, _edit_config(extractor="resnet9000"))


def checkpoint_unknown_type(tmp: Path) -> str | None:
    return _checkpoint_case(tmp, _edit_config(type="nosuch"))


def _foreign_config(ck: Path) -> None:
    """An ACT config.json (with our features) beside our weights."""
    from lerobot.policies.act.configuration_act import ACTConfig

    ours = json.loads((ck / "config.json").read_text())
    ACTConfig(input_features={}, output_features={})._save_pretrained(ck)
    cfg = json.loads((ck / "config.json").read_text())
    cfg.update(input_features=ours["input_features"], output_features=ours["output_features"])
    (ck / "config.json").write_text(json.dumps(cfg))


def checkpoint_foreign_type(tmp: Path) -> str | None:
    """An ACT config.json beside our weights: named before ACT is built (no backbone download)."""
    return _checkpoint_case(tmp, _foreign_config, must_name="names the policy type 'act'")


def checkpoint_truncated_weights(tmp: Path) -> str | None:
    def edit(ck: Path) -> None:
        w = ck / "model.safetensors"
        w.write_bytes(w.read_bytes()[: w.stat().st_size // 2])

    return _checkpoint_case(tmp, edit)


BIN = Path(sys.executable).parent


def _command(tmp: Path, *argv: str) -> tuple[int, str]:
    """A LeRobot console script (``lerobot-eval``, ``lerobot-record``) in its own process: (exit status, stderr)."""
    env = {**os.environ, "HF_LEROBOT_HOME": str(tmp / "hfl"), "OMP_NUM_THREADS": "1"}
    r = subprocess.run([str(BIN / argv[0]), *argv[1:]], capture_output=True, text=True, env=env, timeout=900)
    return r.returncode, r.stderr


def _under_eval(tmp: Path, edit, field: str) -> str | None:
    """lerobot-eval on an edited checkpoint: its traceback's last line is our message naming the file and field."""
    ck = _checkpoint(tmp)
    edit(ck)
    code, err = _command(tmp, "lerobot-eval", "--env.type=wire_insertion", f"--policy.path={ck}",
                         "--env.reference_images=false", "--env.image_size=48", "--env.episode_length=4",
                         "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu",
                         f"--output_dir={tmp / 'eval'}")  # fmt: skip
    lines = [x for x in err.splitlines() if x.strip()]
    last = lines[-1] if lines else ""
    if code == 0 or not last.startswith("lerobot_lhi.errors.") or str(ck) not in last or field not in last:
        return f"exit {code}, last line: {last[:300]!r}"
    return None


def eval_missing_field(tmp: Path) -> str | None:
    return _under_eval(tmp, _edit_config(extractor=None), "without extractor")


def eval_invalid_value(tmp: Path) -> str | None:
    return _under_eval(tmp, _edit_config(extractor="resnet9000"), "config.json: extractor: got 'resnet9000'")


def eval_truncated_weights(tmp: Path) -> str | None:
    def edit(ck: Path) -> None:
        w = ck / "model.safetensors"
        w.write_bytes(w.read_bytes()[: w.stat().st_size // 2])

    return _under_eval(tmp, edit, "model.safetensors is unreadable")


def eval_foreign_type(tmp: Path) -> str | None:
    """An ACT config.json beside our weights under lerobot-eval: LeRobot builds its own ACT from it (which downloads
    its backbone first); no code of ours runs on that path, so this one is expected to fall short."""
    problem = _under_eval(tmp, _foreign_config, "names the policy type 'act'")
    return None if problem is None else f"LeRobot's ACT path, no code of ours runs there: {problem}"


SIM_RECORD = ["--robot.type=lhi_sim_wire", "--robot.env.image_size=32", "--robot.env.reference_images=false",
              "--teleop.type=lhi_sim_oracle", "--teleop.watch=false", "--dataset.repo_id=local/probe",
              "--dataset.single_task=insert the wire", "--dataset.video=false", "--dataset.push_to_hub=false",
              "--display_data=false", "--play_sounds=false"]  # fmt: skip


def sim_robot_fps(tmp: Path) -> str | None:
    """lerobot-record on lhi_sim_wire with LeRobot's default --dataset.fps (30): one line, exit 2, nothing written."""
    root = tmp / "rec"
    code, err = _command(
        tmp, "lerobot-record", *SIM_RECORD, f"--dataset.root={root}", "--dataset.num_episodes=1"
    )
    lines = [x for x in err.splitlines() if x.startswith("lerobot-record: error: ")]
    if code != 2 or len(lines) != 1 or "--dataset.fps" not in lines[0] or "Traceback" in err:
        return f"exit {code}: {(lines or [err[-300:]])[0]!r}"
    return f"{root} was created" if root.exists() else None


def sim_robot_episodes(tmp: Path) -> str | None:
    """lerobot-record, 2 episodes of 3 s (60 frames) on a sim whose episodes last 10 steps: each dataset episode
    holds one sim episode (at most 10 frames), and the 3 s reset period is skipped."""
    root = tmp / "rec"
    code, err = _command(tmp, "lerobot-record", *SIM_RECORD, f"--dataset.root={root}", "--dataset.num_episodes=2",
                         "--robot.env.episode_length=10", "--dataset.episode_time_s=3", "--dataset.reset_time_s=3",
                         "--dataset.fps=20")  # fmt: skip
    if code:
        return f"exit {code}: {err[-300:]!r}"
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    lengths = [int(e["length"]) for e in LeRobotDatasetMetadata("local/probe", root=root).episodes]
    return (
        None if len(lengths) == 2 and max(lengths) <= 10 else f"episode lengths {lengths} (the sim's: <= 10)"
    )


CASES = [
    resume_not_a_dataset,
    resume_only_lookalikes,
    resume_keeps_user_files,
    sigterm_exit_code,
    sigint_exit_code,
    reproduce_done_marker,
    enospc_saving,
    enospc_recording,
    live_recorder_first_episode,
    dangling_symlink,
    checkpoint_missing_field,
    checkpoint_invalid_value,
    checkpoint_unknown_type,
    checkpoint_foreign_type,
    checkpoint_truncated_weights,
    eval_missing_field,
    eval_invalid_value,
    eval_truncated_weights,
    eval_foreign_type,
    sim_robot_fps,
    sim_robot_episodes,
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folders")
    args = ap.parse_args()
    only = {n.strip() for n in args.only.split(",") if n.strip()}
    short = 0
    for case in CASES:
        if only and case.__name__ not in only:
            continue
        tmp = Path(tempfile.mkdtemp(prefix=f"probe_{case.__name__}_"))
        t0 = time.time()
        try:
            problem = case(tmp)
        except BaseException as e:  # noqa: BLE001  (a probe reports, it does not stop)
            problem = f"raised {type(e).__name__}: {str(e)[:300]}"
        finally:
            if not args.keep:
                shutil.rmtree(tmp, ignore_errors=True)
        verdict = (
            "held"
            if problem is None
            else "fell short"
            if not problem.startswith(("skipped", "not probed"))
            else "-"
        )
        short += verdict == "fell short"
        print(f"{verdict:<10} {case.__name__:<30} {time.time() - t0:6.1f} s  {problem or ''}", flush=True)
    return 1 if short else 0


if __name__ == "__main__":
    sys.exit(main())
