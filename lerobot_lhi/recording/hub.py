"""Dataset cards (``datasets_cards/{manual,lhi}.md``) and publishing with LeRobot's ``push_to_hub``.

    lerobot-lhi push --repo_id=<user>/wire_insertion_manual --root=data/manual [--private=true] [--tags='[a,b]']
    lerobot-lhi push --repo_id=... --root=... --dry_run=true     # print the card, upload nothing

``push_dataset`` calls ``LeRobotDataset.push_to_hub`` (create_repo with ``private``, upload_folder, LeRobot's card
template filled with our description/paper/citation, the ``v3.0`` tag), so loaders and the dataset visualiser
work as for any LeRobot dataset. The token is whatever ``huggingface_hub`` finds (``HF_TOKEN`` or the cached
login); this module never reads, prints or writes it.
"""

from __future__ import annotations

import json
import logging
import string
import sys
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path

import numpy as np

from lerobot_lhi.errors import UserError, check_dataset, one_of, read_json, run_main
from lerobot_lhi.recording import features as F
from lerobot_lhi.shipped import shipped_dir

logger = logging.getLogger(__name__)

PAPER_TITLE = "Parallax-based Imitation Learning with Human Intervention for Uncertain Insertion Tasks"
CITATION = (
    "@misc{lhi_wire_insertion,\n"
    f"  title = {{{PAPER_TITLE}}},\n"
    "  note  = {The seed paper of this reproduction (Labeling with Human Intervention, LHI); "
    "authors and venue as published}\n"
    "}"
)
URL = "https://github.com/huggingface/lerobot"
RECORDING_META = "meta/lhi_recording.json"  # our recording runs (commands, configs); LeRobot ignores it
CARD_MODES = ("manual", "lhi")  # a card template each


def check_repo_id(what: str, repo_id: str) -> None:
    """A Hub dataset id, ``<user or org>/<name>`` (huggingface_hub's own rules), else a UserError."""
    from huggingface_hub.errors import HFValidationError
    from huggingface_hub.utils import validate_repo_id

    try:
        validate_repo_id(repo_id)
    except HFValidationError:
        ok = False
    else:
        ok = "/" in repo_id
    if not ok:
        raise UserError(
            what,
            repo_id,
            "<user or org>/<name>, each of letters, digits, '-', '_', '.' (not starting "
            "or ending with '-' or '.', at most 96 characters)",
            "e.g. you/wire_manual",
        )


def write_recording_meta(root: Path, command: str, config) -> None:
    """Append this run (command line + config) to ``meta/lhi_recording.json`` (atomic rewrite)."""
    path = Path(root) / RECORDING_META
    runs = read_json(path, RECORDING_META) if path.exists() else []
    cfg = asdict(config) if is_dataclass(config) else dict(config or {})
    runs.append({"command": command, "config": json.loads(json.dumps(cfg, default=str))})
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(runs, indent=2))
    tmp.replace(path)


def dataset_stats(root: str | Path) -> dict:
    """Episodes, frames, successes, interventions, inferred mode: read straight from the data parquet files."""
    import pyarrow.parquet as pq

    root = Path(root)
    files = sorted((root / "data").glob("*/*.parquet"))
    cols = ["episode_index", F.SUCCESS, F.INTERVENTION, F.POLICY_ACTION]
    tables = [pq.read_table(f, columns=cols) for f in files]
    if not tables:
        return {
            "episodes": 0,
            "frames": 0,
            "successes": 0,
            "interventions": 0,
            "intervention_frames": 0,
            "episodes_with_intervention": 0,
            "mode": "manual",
        }
    ep = np.concatenate([t["episode_index"].to_numpy() for t in tables])
    succ = np.concatenate([t[F.SUCCESS].to_numpy(zero_copy_only=False) for t in tables]).astype(bool)
    c = np.concatenate([t[F.INTERVENTION].to_numpy(zero_copy_only=False) for t in tables]).astype(bool)
    pol = np.concatenate([np.stack(t[F.POLICY_ACTION].to_numpy(zero_copy_only=False)) for t in tables])
    starts = c & ~np.r_[False, c[:-1] & (ep[1:] == ep[:-1])]
    return {
        "episodes": int(len(np.unique(ep))),
        "frames": int(len(ep)),
        "successes": int(len(np.unique(ep[succ]))),
        "interventions": int(starts.sum()),
        "intervention_frames": int(c.sum()),
        "episodes_with_intervention": int(len(np.unique(ep[c]))),
        "mode": "lhi" if (np.abs(pol).sum() > 0 or c.any()) else "manual",
    }


def cards_dir() -> Path:
    """The card templates: ``lerobot_lhi/datasets_cards/`` in an installed wheel (package data), the repository's
    top-level ``datasets_cards/`` in a source checkout or an editable install (``shipped.shipped_dir``)."""
    return shipped_dir("datasets_cards")


def card_templates() -> dict[str, str]:
    """The card templates by name: one per recording mode (``manual``, ``lhi``) and ``common_scene``."""
    templates = {}
    for name in ("common_scene", *CARD_MODES):
        path = cards_dir() / f"{name}.md"
        if not path.exists():
            raise FileNotFoundError(
                f"dataset-card template {path} is missing: reinstall lerobot-lhi (the wheel ships "
                "datasets_cards/ as lerobot_lhi/datasets_cards/)"
            )
        templates[name] = path.read_text()
    return templates


def render_card_description(root: str | Path, repo_id: str, mode: str | None = None) -> str:
    """The Markdown body of our card (LeRobot's template wraps it with the YAML header and info.json)."""
    root = Path(root)
    st = dataset_stats(root)
    mode = mode or st["mode"]
    templates = card_templates()
    info = check_dataset(root, "--root")
    one_of("--mode", mode, CARD_MODES)
    runs = read_json(root / RECORDING_META, RECORDING_META) if (root / RECORDING_META).exists() else []
    cfg = runs[-1]["config"] if runs else {}
    cams = [
        k.removeprefix(F.IMAGE_PREFIX)
        for k, ft in info["features"].items()
        if ft["dtype"] in ("image", "video")
    ]
    size = next(
        (ft["shape"][0] for ft in info["features"].values() if ft["dtype"] in ("image", "video")), "?"
    )
    noise = cfg.get("noise") or {}
    noise_md = (
        "\n".join(["| parameter | value |", "|---|---|"] + [f"| `{k}` | {v} |" for k, v in noise.items()])
        if noise
        else "(recording configuration not found in meta/lhi_recording.json)"
    )
    n_ep = max(1, st["episodes"])
    values = {
        "repo_id": repo_id,
        "episodes": st["episodes"],
        "frames": st["frames"],
        "fps": info["fps"],
        "cameras": ", ".join(f"`{c}`" for c in cams),
        "image_size": size,
        "task": F.TASK,
        "outcomes": f"{st['successes']}/{st['episodes']} episodes end in a successful insertion "
        f"({st['successes'] / n_ep:.0%})",
        "interventions": f"{st['interventions']} intervention segments, {st['intervention_frames']} recovery frames "
        f"({st['intervention_frames'] / max(1, st['frames']):.1%} of frames), in "
        f"{st['episodes_with_intervention']}/{st['episodes']} episodes",
        "lighting": (cfg.get("env") or {}).get("lighting", "see the recording command"),
        "operator": {
            "oracle": "the scene's scripted oracle, headless",
            "human": "a person with a LeRobot teleoperator",
        }.get(cfg.get("operator"), cfg.get("operator", "unknown")),
        "policy": (cfg.get("policy") or {}).get("path") or "unknown",
        "trigger": {
            "failure": 'once a failure pattern has happened (the paper\'s "falls into errors like Fig. 5")',
            "imminent": "when a failure is imminent (near the face and off the hole's line, or early bending)",
            "mixed": "once a failure happened or when it is imminent, drawn per episode",
        }.get(cfg.get("lhi_trigger"), "when a failure happens or is imminent"),
        "noise": noise_md,
        "command": " ; ".join(r["command"] for r in runs) or "unknown",
        "features": F.features_markdown(info["features"]),
        "mode": mode,
    }
    values["scene"] = string.Template(templates["common_scene"]).safe_substitute(values)
    return string.Template(templates[mode]).safe_substitute(values)


def build_card(
    root: str | Path,
    repo_id: str,
    mode: str | None = None,
    tags: list[str] | None = None,
    license: str = "apache-2.0",
):
    """The full card exactly as ``push_to_hub`` would upload it (LeRobot's template + our description)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.datasets.utils import create_lerobot_dataset_card

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    return create_lerobot_dataset_card(
        tags=card_tags(root, mode, tags),
        dataset_info=meta.info,
        license=license,
        repo_id=repo_id,
        **card_kwargs(root, repo_id, mode),
    )


def card_tags(root, mode: str | None, tags: list[str] | None) -> list[str]:
    mode = mode or dataset_stats(root)["mode"]
    extra = ["lerobot-lhi", "wire-insertion", "simulation", "mujoco", "stereo", f"{mode}-demonstrations"]
    if mode == "lhi":
        extra.append("human-intervention")
    return list(dict.fromkeys(extra + list(tags or [])))


def card_kwargs(root, repo_id: str, mode: str | None) -> dict:
    return {
        "dataset_description": render_card_description(root, repo_id, mode),
        "paper": PAPER_TITLE,
        "citation_bibtex": CITATION,
        "url": URL,
    }


def push_dataset(
    root: str | Path,
    repo_id: str,
    mode: str | None = None,
    private: bool = False,
    tags: list[str] | None = None,
    license: str = "apache-2.0",
    branch: str | None = None,
    push_videos: bool = True,
) -> None:
    """Publish ``root`` to the Hub as ``repo_id`` with LeRobot's ``push_to_hub`` and our card."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    ds.push_to_hub(
        branch=branch,
        tags=card_tags(root, mode, tags),
        license=license,
        private=private,
        push_videos=push_videos,
        **card_kwargs(root, repo_id, mode),
    )
    logger.info("pushed %s (%d episodes) to the Hub as %s", root, ds.meta.total_episodes, repo_id)


@dataclass
class PushConfig:
    # Hub repo id, <user or org>/<name>.
    repo_id: str = ""
    # The local dataset folder (as recorded by `lerobot-lhi record`).
    root: str = ""
    # manual | lhi (inferred from the data when unset).
    mode: str | None = None
    # Create the Hub repo as private.
    private: bool = False
    # Extra card tags (LeRobot, lerobot-lhi, wire-insertion, ... are always added).
    tags: list[str] = field(default_factory=list)
    # License identifier for the card.
    license: str = "apache-2.0"
    # Push to this branch instead of main.
    branch: str | None = None
    # Upload videos/ too (false: data and metadata only).
    push_videos: bool = True
    # Print the card and upload nothing.
    dry_run: bool = False

    def __post_init__(self) -> None:
        if not self.repo_id or not self.root:
            raise UserError(
                "--repo_id and --root are required", fix="e.g. --repo_id=you/wire_manual --root=data/manual"
            )
        check_repo_id("--repo_id", self.repo_id)
        if self.mode is not None:
            one_of("--mode", self.mode, CARD_MODES)
        if self.branch is not None and not self.branch.strip():
            raise UserError("--branch", self.branch, "a branch name (or leave it unset for main)")


def main(argv: list[str] | None = None) -> None:
    """``lerobot-lhi push``: parse ``argv`` (default: ``sys.argv[1:]``), then publish (or print the card)."""
    import draccus

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = draccus.parse(PushConfig, args=sys.argv[1:] if argv is None else argv, prog="lerobot-lhi push")
    check_dataset(cfg.root, "--root")
    if cfg.dry_run:
        print(build_card(cfg.root, cfg.repo_id, cfg.mode, cfg.tags, cfg.license).content)
        return
    push_dataset(
        cfg.root, cfg.repo_id, cfg.mode, cfg.private, cfg.tags, cfg.license, cfg.branch, cfg.push_videos
    )


if __name__ == "__main__":
    run_main("lerobot-lhi push", main, sys.argv[1:])
