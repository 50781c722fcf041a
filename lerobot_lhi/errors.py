"""The one error a user's mistake raises, and helpers that read user-supplied files into it.

A :class:`UserError` is a bad flag, option or file, never a bug: ``lerobot-lhi`` prints its message alone (no
traceback, exit code 2; ``--debug`` or ``LEROBOT_LHI_DEBUG=1`` shows the traceback). Every message has the same
shape: what was wrong, the value, what is allowed, what to do. It is a ``ValueError``, so library callers that
catch ``ValueError`` (gymnasium's conventions, LeRobot's config checks) keep working.

Imports nothing of ours, so every layer may raise it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

_UNSET: Any = object()


class _Shaped(Exception):
    """The message shape of a user's mistake: ``(what, value, allowed, fix)`` -> "what: got value; expected
    allowed. fix"."""

    def __init__(self, what: str, value: Any = _UNSET, allowed: str | None = None, fix: str | None = None):
        self.what, self.value, self.allowed, self.fix = what, value, allowed, fix
        msg = what if value is _UNSET else f"{what}: got {_show(value)}"
        if allowed:
            msg += f"; expected {allowed}"
        if fix:
            msg += f". {fix[:1].upper()}{fix[1:]}"
        super().__init__(msg)


class UserError(_Shaped, ValueError):
    """``UserError(what, value, allowed, fix)`` -> "what: got value; expected allowed. fix".

    ``what`` names the flag, option or file (``--env.image_size``, ``meta/info.json of data/x``); ``value`` is what
    was given (omit it when ``what`` says it all); ``allowed`` what would be accepted; ``fix`` what to do now.
    """


class CheckpointError(_Shaped):
    """A field of a checkpoint's ``config.json`` is wrong, found while LeRobot's loader parses the file (in
    ``lerobot-eval`` or ``lerobot-train --policy.path``, whose tracebacks the user sees). The same message as a
    :class:`UserError`, but not a ``ValueError`` on purpose: draccus replaces a ``ValueError`` raised while it builds
    a config by its own ``ParsingError: Couldn't instantiate class LHIConfig``, which would be the traceback's last
    line; this one passes through, so the last line is the checkpoint's problem. :func:`user_error` takes it as a
    user's mistake, like a UserError."""


CHECKPOINT_CONFIG_FIX = (
    "the checkpoint's config.json was edited or comes from another policy: "
    "restore it from the run that saved it"
)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 200 else text[:200] + "..."


def one_of(what: str, value: Any, choices, fix: str | None = None) -> None:
    """Raise a UserError unless ``value`` is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise UserError(what, value, "one of " + ", ".join(map(str, choices)), fix)


def in_range(
    what: str,
    value: Any,
    lo: float | None = None,
    hi: float | None = None,
    fix: str | None = None,
    integer: bool = False,
) -> None:
    """Raise a UserError unless ``lo <= value <= hi`` (either bound may be None) and finite (an int if asked)."""
    ok = (
        isinstance(value, int)
        and not isinstance(value, bool)
        or isinstance(value, float)
        and math.isfinite(value)
    )
    ok = ok and (not integer or isinstance(value, int) or value.is_integer())
    ok = ok and (lo is None or value >= lo) and (hi is None or value <= hi)
    if not ok:
        kind = "an integer" if integer else "a finite number"
        bounds = (
            f" in [{lo}, {hi}]"
            if lo is not None and hi is not None
            else f" >= {lo}"
            if lo is not None
            else f" <= {hi}"
            if hi is not None
            else ""
        )
        raise UserError(what, value, kind + bounds, fix)


def read_json(path: str | Path, what: str | None = None, fix: str | None = None) -> Any:
    """``json.loads`` of a file, or a UserError naming the file (missing, empty or not JSON)."""
    path = Path(path)
    what = what or str(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserError(f"{what} ({path}) does not exist", fix=fix) from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise UserError(f"{what} ({path}) cannot be read ({e.__class__.__name__})", fix=fix) from None
    if not text.strip():
        raise UserError(f"{what} ({path}) is empty", fix=fix)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise UserError(f"{what} ({path}) is not valid JSON ({e})", fix=fix) from None


def debug_enabled() -> bool:
    """``LEROBOT_LHI_DEBUG=1`` (or ``lerobot-lhi --debug``): user errors show their traceback too."""
    import os

    return os.environ.get("LEROBOT_LHI_DEBUG", "").lower() not in ("", "0", "false", "no")


def user_error(exc: BaseException) -> BaseException | None:
    """The user error behind ``exc``, if it is one: a UserError (draccus wraps those raised in a config's
    ``__post_init__``: the UserError is then its cause), or draccus refusing a flag's value (``--episodes=abc``,
    its message names the flag). None for anything else: a bug."""
    seen = exc
    while seen is not None:
        if isinstance(seen, (UserError, CheckpointError)):
            return seen
        seen = seen.__cause__ or seen.__context__
    if any(
        c.__module__.startswith("draccus") and c.__name__ == "DraccusException" for c in type(exc).__mro__
    ):
        cause = exc.__cause__
        # a config's own ValueError (e.g. LeRobot's): draccus says only "Couldn't instantiate"; keep the reason
        return UserError(f"{exc} ({cause})") if isinstance(cause, (ValueError, TypeError)) else exc
    return None


def run_main(prog: str, main, argv: list[str], debug: bool = False):
    """Run a command's ``main(argv)``: a user error prints ``prog: error: <message>`` to stderr and exits 2; a bug
    keeps its traceback (so does every error with ``debug`` or ``LEROBOT_LHI_DEBUG=1``)."""
    import sys

    try:
        return main(argv)
    except Exception as e:  # noqa: BLE001
        err = user_error(e)
        if err is None or debug or debug_enabled():
            raise
        print(f"{prog}: error: {err}", file=sys.stderr)
        sys.exit(2)


# the names an LHI policy's weights start with (LHIPolicy.model's extractor and insertion module): seen beside a
# config.json of another type, the two files come from different runs
LHI_WEIGHT_PREFIXES = ("model.extractor.", "model.insertion.")


def check_checkpoint(
    path: str | Path, what: str = "--policy.path", error: type[UserError] = UserError
) -> dict:
    """A LeRobot policy checkpoint folder: ``config.json`` is a JSON object with a ``type`` and ``model.safetensors``
    has a readable header (a truncated copy fails here, naming the file, instead of deep inside the loader).
    Returns the parsed config. Reads only the safetensors header, never the weights. Raises ``error``."""
    path = Path(path)
    fix = "point it at a pretrained_model folder written by lerobot-train (config.json + model.safetensors)"
    if not path.is_dir():
        raise error(f"{what}={path} is not a folder", fix=fix)
    if not (path / "config.json").is_file():
        raise error(f"{what}={path}: no config.json there", fix=fix)
    try:
        cfg = read_json(path / "config.json", f"{what}: config.json", fix=fix)
    except UserError as e:
        raise error(str(e)) from None
    if not isinstance(cfg, dict) or not isinstance(cfg.get("type"), str):
        raise error(f'{what}: {path / "config.json"} is not a LeRobot policy config (no "type" key)', fix=fix)
    weights = path / "model.safetensors"
    if not weights.is_file():
        raise error(f"{what}: {weights} does not exist", fix=fix)
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(weights), framework="pt") as f:
            keys = list(f.keys())
    except (SafetensorError, OSError) as e:
        raise error(
            f"{what}: {weights} is unreadable ({e}); the file is truncated or not a safetensors file",
            fix="copy it again or use another checkpoint",
        ) from None
    ours = [p for p in LHI_WEIGHT_PREFIXES if any(k.startswith(p) for k in keys)]
    if cfg["type"] != "lhi" and len(ours) == len(LHI_WEIGHT_PREFIXES):
        # checked before LeRobot builds that policy (ACT's would download its backbone first)
        raise error(
            f"{what}: {path / 'config.json'} names the policy type {cfg['type']!r}, but {weights} holds an 'lhi' "
            f"policy's weights ({', '.join(p + '*' for p in ours)})",
            fix="the two files come from different runs: copy the checkpoint folder again, or restore its "
            "config.json from the run that saved the weights",
        )
    check_policy_config(path / "config.json", cfg, what, error)
    return cfg


def check_policy_config(
    config_json: str | Path, cfg: dict, what: str = "--policy.path", error: type[UserError] = UserError
) -> None:
    """A checkpoint's ``config.json`` (parsed: ``cfg``) as LeRobot will load it: its ``type`` is an installed policy,
    it has every field of that policy's own config (LeRobot fills a missing one with its default, silently: a
    checkpoint without ``extractor`` became another architecture than its weights), and its values pass the
    config's checks. Each problem is named as the file's, with its path, never as a flag the user did not pass.
    Loads no weights and builds no model."""
    import dataclasses

    from lerobot.configs.policies import PreTrainedConfig

    register_policy_types()
    config_json = Path(config_json)
    fix = CHECKPOINT_CONFIG_FIX
    kind = cfg["type"]
    try:
        cls = PreTrainedConfig.get_choice_class(kind)
    except Exception:  # noqa: BLE001  (draccus' registry: a KeyError or its own error, by version)
        raise error(
            f"{what}: {config_json} names the policy type {kind!r}, which is not installed here",
            f"one of {', '.join(sorted(PreTrainedConfig.get_known_choices()))}",
            fix="install the plugin that trained it, or use another checkpoint",
        ) from None
    base = {f.name for f in dataclasses.fields(PreTrainedConfig)}
    own = [f.name for f in dataclasses.fields(cls) if f.init and f.name not in base]
    missing = [name for name in own if name not in cfg]
    if missing:
        raise error(
            f"{what}: {config_json} is a {kind!r} config without {', '.join(missing)} (lerobot-train writes every "
            "field; a missing one would be its default, which may not be what the weights were trained as)",
            fix=fix,
        )
    try:
        PreTrainedConfig.from_pretrained(str(config_json.parent))
    except Exception as e:  # noqa: BLE001  (what LeRobot's loader raises is a checkpoint problem here)
        cause = user_error(e)
        if isinstance(cause, CheckpointError):  # our config named the file and its field already
            raise error(f"{what}: {cause}") from None
        if cause is None and not isinstance(e, (ValueError, TypeError)):
            raise
        raise error(
            f"{what}: {config_json} holds an invalid {kind!r} config: {cause or e}", fix=fix
        ) from None


def register_policy_types() -> None:
    """Make every policy type loadable by name in this process, as LeRobot's scripts do: LeRobot's own (act,
    diffusion, ...) register when its policies package is imported, plugins' through its plugin discovery."""
    import lerobot.policies  # noqa: F401
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()


def check_dataset(root: str | Path, what: str) -> dict:
    """A local LeRobotDataset folder: ``meta/info.json`` exists and is a LeRobot info file. Returns it."""
    root = Path(root)
    fix = "point it at a folder written by lerobot-lhi record (or any LeRobotDataset v3)"
    if not root.is_dir():
        raise UserError(f"{what}={root} is not a LeRobot dataset (no such folder)", fix=fix)
    if not (root / "meta" / "info.json").is_file():
        raise UserError(f"{what}={root} is not a LeRobot dataset (no meta/info.json)", fix=fix)
    info = read_json(
        root / "meta" / "info.json",
        f"{what}: meta/info.json",
        fix="the dataset's metadata is damaged: restore the file from a copy, or record the set again",
    )
    if (
        not isinstance(info, dict)
        or not isinstance(info.get("features"), dict)
        or "total_episodes" not in info
    ):
        raise UserError(
            f"{what}: {root / 'meta' / 'info.json'} is not a LeRobot info file (no features / "
            "total_episodes)",
            fix="restore the file from a copy, or record the set again",
        )
    return info


def check_device(what: str, device: str) -> None:
    """A torch device string that this machine has (``cpu``, ``cuda``, ``cuda:1``, ``mps``)."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise UserError(what, device, "a torch device: cpu, cuda, cuda:<index> or mps") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UserError(what, device, "a device this machine has", "no CUDA GPU is visible here: use cpu")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise UserError(what, device, f"cuda:0 .. cuda:{torch.cuda.device_count() - 1}")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise UserError(what, device, "a device this machine has", "MPS is not available here: use cpu")
    if dev.type not in ("cpu", "cuda", "mps"):
        raise UserError(what, device, "cpu, cuda, cuda:<index> or mps")
