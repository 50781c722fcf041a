"""The private names of LeRobot and torch that the policy (and the policy benchmark) needs, reached here only:
:class:`SavesSettings` and :class:`ChecksSafetensors` (hooks LeRobot's saving and loading call without a public way
in, each checked when a class using it is defined), :func:`fast_cpu_bf16` (torch's private CPU checks),
:func:`clear_action_queue` (a chunking policy's queue), and the readers of LeRobot's state that change nothing:
:func:`config_being_loaded` (which checkpoint's config.json is being parsed) and :func:`lerobot_record_config` /
:func:`lerobot_record_loop` (``lerobot-record``'s rate and episodes, for the sim robot; the one write: its
``exit_early`` event, as the right-arrow key sets it).
"""

from __future__ import annotations

import inspect
from importlib.metadata import version

from lerobot_lhi.lerobot_compat import CHECKED_ON, LeRobotChanged, require


# Retired by: a public serialisation hook of `PreTrainedConfig` (a field saved as given), or `use_amp="auto"` resolved
# by LeRobot itself. Still needed while tests/test_compat_upstream.py::test_saves_settings_is_still_needed passes.
class SavesSettings:
    """Mixin for a ``PreTrainedConfig`` whose ``__post_init__`` resolves settings for the machine it runs on
    (``LHIConfig.use_amp="auto"``): config.json gets each setting as it was given (``self._settings``: field ->
    value), so a checkpoint does not carry one machine's answer to another.

    LeRobot writes config.json in ``PreTrainedConfig._save_pretrained(save_directory)``, which
    ``PreTrainedPolicy`` calls directly: the one place to do it."""

    _settings: dict

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        from lerobot.configs.policies import PreTrainedConfig

        # checked when the subclass is defined: an override of a renamed hook would never run, silently
        require("SavesSettings", PreTrainedConfig, "_save_pretrained", ("save_directory",))

    def _save_pretrained(self, save_directory) -> None:
        resolved = {name: getattr(self, name) for name in self._settings}
        for name, value in self._settings.items():
            setattr(self, name, value)
        try:
            super()._save_pretrained(save_directory)
        finally:
            for name, value in resolved.items():
                setattr(self, name, value)


# Retired by: `from_pretrained` names an unreadable `model.safetensors` (catches `SafetensorError` with the path).
# Still needed while tests/test_compat_upstream.py::test_checks_safetensors_is_still_needed passes.
class ChecksSafetensors:
    """Mixin for a ``PreTrainedPolicy``: ``from_pretrained`` checks model.safetensors' header first, so a truncated or
    foreign file is a UserError naming it instead of an error inside safetensors.

    LeRobot reads the weights in the classmethod ``PreTrainedPolicy._load_as_safetensor(model, model_file,
    map_location, strict)``, after the config: the one place that sees the file."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        from lerobot.policies.pretrained import PreTrainedPolicy

        require(
            "ChecksSafetensors",
            PreTrainedPolicy,
            "_load_as_safetensor",
            ("model", "model_file", "map_location", "strict"),
        )

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        from safetensors import SafetensorError, safe_open

        from lerobot_lhi.errors import UserError

        try:
            with safe_open(model_file, framework="pt") as f:
                f.keys()
        except (SafetensorError, OSError) as e:
            raise UserError(
                f"{cls.__name__}: {model_file} is unreadable ({e})",
                fix="the file is truncated or not a safetensors file: copy the checkpoint again",
            ) from None
        return super()._load_as_safetensor(model, model_file, map_location, strict)


# Retired by: a public torch query for native CPU bf16 (`torch.backends.cpu.get_cpu_capability()` names only the
# vector ISA). Still needed while tests/test_compat_upstream.py::test_fast_cpu_bf16_is_still_needed passes.
def fast_cpu_bf16() -> bool:
    """True where the CPU has bf16 instructions (AVX512-BF16 or AMX). Elsewhere bf16 is emulated and slower than
    fp32: ~6x for a CNN² training step on an AVX2-only EPYC, 2.6x on an AVX-512 Xeon without AVX512-BF16 (128², one
    thread). torch says so only through private checks (``torch.cpu._is_avx512_bf16_supported``,
    ``_is_amx_tile_supported``); oneDNN's ``torch.ops.mkldnn._is_mkldnn_bf16_supported`` also says yes for plain
    AVX-512, so it cannot be the test. A torch without them: False, fp32 (the safe side)."""
    import torch

    checks = [
        getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    ]
    try:
        return any(bool(check()) for check in checks if callable(check))
    except Exception:  # noqa: BLE001  (a private check that changed its mind about its arguments: fp32)
        return False


# Retired by: a public way to drop a chunking policy's queued actions (`reset()` also clears the observation history).
# Still needed while tests/test_compat_upstream.py::test_clear_action_queue_is_still_needed passes.
def clear_action_queue(policy) -> None:
    """Empty a LeRobot chunking policy's queued actions (``policy._queues["action"]``: Diffusion keeps them there),
    so that the next ``select_action`` predicts a new chunk (the policy benchmark times that)."""
    queues = getattr(policy, "_queues", None)
    if not isinstance(queues, dict) or "action" not in queues:
        raise LeRobotChanged(
            f"lerobot_compat.clear_action_queue: {type(policy).__name__}._queues is no longer a dict "
            f"with an 'action' queue in lerobot {version('lerobot')} (checked on "
            f"{', '.join(CHECKED_ON)})."
        )
    queues["action"].clear()


def _frame_running(code, patch: str, where: str, names: tuple[str, ...]):
    """The innermost frame on this thread's stack running ``code`` (None where none does), once ``code`` is checked
    to still have the locals ``names`` that the reader ``patch`` takes from it (``where``: LeRobot's function)."""
    import sys

    if not set(names) <= set(code.co_varnames):
        raise LeRobotChanged(
            f"lerobot_compat.{patch}: {where} has no {' / '.join(names)} in lerobot {version('lerobot')} "
            f"(checked on {', '.join(CHECKED_ON)})"
        )
    frame = sys._getframe(1)
    while frame is not None and frame.f_code is not code:
        frame = frame.f_back
    return frame


# Retired by: LeRobot passing the checkpoint path to the config it parses (it parses a temporary copy).
def config_being_loaded() -> tuple[str, tuple[str, ...]] | None:
    """The checkpoint whose ``config.json`` LeRobot's ``PreTrainedConfig.from_pretrained`` is parsing on this
    thread's stack, as ``(its folder or hub id, the fields its CLI overrides set)``; None for a config built from
    flags alone (``--policy.type=lhi``).

    LeRobot parses a temporary copy of the file with draccus, so a config's ``__post_init__`` cannot tell a value
    of the checkpoint's from one of a flag's; the loader's own frame holds both (``model_id``, ``cli_overrides``).
    Only read (on an error path, to name the file), never changed."""

    from lerobot.configs.policies import PreTrainedConfig

    code = PreTrainedConfig.from_pretrained.__func__.__code__
    frame = _frame_running(
        code, "config_being_loaded", "PreTrainedConfig.from_pretrained", ("model_id", "cli_overrides")
    )
    if frame is None:
        return None
    local = frame.f_locals
    overrides = tuple(
        a.split("=", 1)[0].removeprefix("--") for a in local.get("cli_overrides") or () if isinstance(a, str)
    )
    return str(local["model_id"]), overrides


# Retired by: a robot hook in lerobot-record for the dataset rate and episode boundaries.
def _lerobot_record_frame(name: str, names: tuple[str, ...]):
    """The innermost frame of ``lerobot.scripts.lerobot_record.<name>`` on this thread's stack (None where the
    process is not inside LeRobot's ``lerobot-record``), checked to hold the local ``names``."""
    import sys

    module = sys.modules.get("lerobot.scripts.lerobot_record")
    fn = getattr(module, name, None)
    if fn is None:
        return None
    fn = inspect.unwrap(fn)  # record is wrapped by LeRobot's parser (functools.wraps)
    # record_loop by safe_stop_image_writer, which keeps it in its closure only
    inner = [
        c.cell_contents for c in fn.__closure__ or () if getattr(c.cell_contents, "__name__", "") == name
    ]
    code = (inner[0] if inner else fn).__code__
    return _frame_running(code, f"lerobot_record_{name}", f"lerobot_record.{name}", names)


def lerobot_record_config():
    """``lerobot-record``'s ``RecordConfig`` while its ``record(cfg)`` runs on this thread's stack (a robot made
    there, before the dataset is created, can refuse a ``--dataset.*`` it cannot honour), else None. LeRobot hands a
    robot nothing of the recording: this reads the caller's frame, never changes it."""
    frame = _lerobot_record_frame("record", ("cfg",))
    return None if frame is None else frame.f_locals["cfg"]


def lerobot_record_loop() -> tuple[dict, bool, float] | None:
    """Inside ``lerobot-record``'s ``record_loop`` (it calls the robot's ``get_observation`` / ``send_action``):
    ``(events, recording, episode)``, else None. ``events`` is its keyboard-events dict, the loop's one way to end an
    episode early (``events["exit_early"] = True``, what the right-arrow key does); ``recording``: the loop writes a
    dataset episode (False: the reset period between two); ``episode``: the loop's start time, new for each
    ``record_loop`` call. A robot that knows where its episodes end (a simulation) uses them to make one of its
    episodes one dataset episode; LeRobot offers a robot no hook for it."""
    frame = _lerobot_record_frame("record_loop", ("events", "dataset", "start_episode_t"))
    if frame is None:
        return None
    local = frame.f_locals
    return local["events"], local["dataset"] is not None, local["start_episode_t"]
