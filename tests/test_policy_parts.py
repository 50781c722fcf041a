"""The policy's helpers: the stage-2 feature table, the step-trace hook, and a saved config free of host values."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

from lerobot_lhi.policy.configuration_lhi import INTERVENTION, LEFT, RIGHT
from lerobot_lhi.policy.feature_table import FeatureTable, frame_batches
from lerobot_lhi.policy.modeling_lhi import LHIPolicy
from lerobot_lhi.policy.trace import StepTrace

sys.path.insert(0, str(Path(__file__).parent))
from policy_fixtures import make_dataset  # noqa: E402
from test_policy_model import make_config, obs  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _hermetic(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


def test_table_windows_stay_inside_the_episode_and_after_a_recovery_segment():
    # frames 0-3 episode 0, 4-9 episode 1 with an intervention at 5-6; feature of frame i = i
    ep = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1, 1, 1])
    y = torch.tensor([0, 0, 0, 0, 0, 1, 1, 0, 0, 0.0])
    batches = [{"index": torch.arange(10), "episode_index": ep, INTERVENTION: y[:, None]}]
    table = FeatureTable.build(lambda b: b["index"].float()[:, None], batches, INTERVENTION)
    seq, valid = table.window(torch.tensor([1, 5, 9]), length=4)
    assert seq[1, :, 0].tolist() == [2, 3, 4, 5]
    assert valid.tolist() == [
        [False, False, True, True],  # frame 1: two frames before the episode start
        [False, False, True, True],  # frame 5: frames 2-3 are episode 0
        [False, True, True, True],
    ]  # frame 9: frame 6 ends a recovery segment


def test_fast_image_read_equals_lerobot_dataset_items(tmp_path):
    ds = make_dataset(tmp_path / "d", n_episodes=2, ep_len=5, lhi=True)
    fast = list(frame_batches(ds, (LEFT, RIGHT), INTERVENTION, batch_size=4))
    items = [ds[i] for i in range(len(ds))]
    assert sum(len(b["index"]) for b in fast) == len(items) == 10
    for key in (LEFT, RIGHT, "index", "episode_index", INTERVENTION):
        got = torch.cat([b[key].reshape(len(b["index"]), -1) for b in fast])
        want = torch.stack([it[key].reshape(-1) for it in items])
        assert torch.equal(got.to(want.dtype), want), key
    # data-parallel build: three processes' contiguous shares cover every frame once, in order
    shares = [
        list(frame_batches(ds, (LEFT, RIGHT), INTERVENTION, batch_size=4, shard=(i, 3))) for i in range(3)
    ]
    assert [len(b["index"]) for s in shares for b in s] == [3, 3, 4]
    assert torch.cat([b["index"] for s in shares for b in s]).tolist() == list(range(10))


def test_step_trace_numbers_episodes_from_reset(tmp_path):
    path = tmp_path / "trace.jsonl"
    pol = LHIPolicy(make_config(stage="recovery", classifier="frame", trace_path=str(path))).eval()
    for _ in range(2):  # two episodes of 3 steps, as lerobot-eval runs them
        pol.reset()
        for t in range(3):
            pol.select_action(obs(seed=t))
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert [(r["episode"], r["t"]) for r in rows] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert rows[0]["p"] == pol.step_history[0]["p"] and set(rows[0]) == {"episode", "t", *pol.last_info}
    assert isinstance(pol._step_hooks[0], StepTrace)


@pytest.mark.skipif(
    not Path("/proc/cpuinfo").exists(), reason="reads the CPU's flags from Linux's /proc/cpuinfo"
)
def test_use_amp_auto_turns_bf16_on_only_where_the_cpu_has_bf16_instructions():
    """An AVX-512 Xeon without AVX512-BF16 passes oneDNN's bf16 check yet trains 2.6x slower under autocast."""
    from lerobot_lhi.policy.configuration_lhi import fast_cpu_bf16

    flags = next(
        (
            line.split(":", 1)[1].split()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("flags")
        ),
        [],
    )
    assert fast_cpu_bf16() == bool({"avx512_bf16", "amx_bf16"} & set(flags))
    assert make_config().use_amp == fast_cpu_bf16()


def test_saved_config_keeps_use_amp_auto(tmp_path):
    from lerobot.configs.policies import PreTrainedConfig

    pol = LHIPolicy(make_config())
    assert isinstance(pol.config.use_amp, bool)  # resolved for this machine, what lerobot-train reads
    pol.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["use_amp"] == "auto"
    assert isinstance(PreTrainedConfig.from_pretrained(tmp_path).use_amp, bool)
    pinned = make_config(use_amp=False)
    pinned._save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["use_amp"] is False
    with pytest.raises(ValueError, match="use_amp"):
        make_config(use_amp="sometimes")
