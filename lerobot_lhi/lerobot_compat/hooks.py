"""The private names of LeRobot and torch that the policy (and the policy benchmark) needs, reached here only:
:class:`SavesSettings` and :class:`ChecksSafetensors` (hooks LeRobot's saving and loading call without a public way
in, each checked when a class using it is defined), :func:`fast_cpu_bf16` (torch's private CPU checks) and
:func:`clear_action_queue` (a chunking policy's queue).
"""

from __future__ import annotations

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
