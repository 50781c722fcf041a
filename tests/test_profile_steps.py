"""benchmarks/profile_steps.py: its timers attribute each call to the chain of calls it ran inside, and put back what
they wrapped; the commands it profiles are the ones the pipeline's stages build."""

import importlib.util
import threading
from pathlib import Path

import pytest

from lerobot_lhi.experiments.plan import PRESETS


@pytest.fixture(scope="module")
def prof():
    spec = importlib.util.spec_from_file_location(
        "profile_steps", Path(__file__).parents[1] / "benchmarks" / "profile_steps.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class Box:
    def outer(self, n):
        return [self.inner() for _ in range(n)]

    def inner(self):
        return 1

    @classmethod
    def make(cls, x):
        return cls, x


def test_a_call_is_timed_inside_the_chain_of_calls_it_ran_in_and_the_originals_come_back(prof):
    t = prof.Timers()
    originals = {name: Box.__dict__[name] for name in ("outer", "inner", "make")}
    t.wrap(Box, "outer")
    t.wrap(Box, "inner")
    t.wrap(Box, "make", "make it")
    assert Box().outer(3) == [1, 1, 1]
    assert Box.make(5) == (Box, 5)
    worker = threading.Thread(target=Box().inner)  # another thread: a chain of its own
    worker.start()
    worker.join()
    assert {p: row[0] for p, row in t.rows.items()} == {
        "outer/inner": 3,
        "outer": 1,
        "make it": 1,
        "inner": 1,
    }
    assert t.rows["outer"][1] >= t.rows["outer/inner"][1] >= 0.0
    assert prof.total(t.rows, "inner") == [
        4,
        *(t.rows["outer/inner"][i] + t.rows["inner"][i] for i in (1, 2)),
    ]
    assert prof.total(t.rows, "inner", under="outer")[0] == 3
    t.restore()
    assert {name: Box.__dict__[name] for name in originals} == originals
    assert Box.make(1) == (Box, 1)


def test_a_wrapped_generator_times_each_item_it_hands_out(prof):
    import types

    mod = types.SimpleNamespace(gen=lambda n: iter(range(n)))
    t = prof.Timers()
    t.wrap_generator(mod, "gen", "next item")
    assert list(mod.gen(4)) == [0, 1, 2, 3]
    assert t.rows["next item"][0] == 5  # 4 items, then the call that ends it


def test_the_profiled_commands_are_the_ones_the_stages_build(prof, tmp_path):
    from dataclasses import replace

    from lerobot_lhi.experiments.stages import record

    preset = replace(PRESETS["quick"], manual_episodes=3)
    p = prof.Profile(tmp_path, preset, threads=1)
    cmd = p.built(lambda: record.run(p.pipe, "manual", "lab", 3, 0))
    assert Path(cmd[0]).name == "lerobot-lhi" and cmd[1] == "record"
    assert {"--episodes=3", "--dataset.storage=image", "--env.image_size=128"} <= set(cmd)
    assert not (tmp_path / "run" / "logs" / "record_manual_lab.log").exists()  # built, not run
    assert prof.pipeline_env(1)["OMP_NUM_THREADS"] == "1"
