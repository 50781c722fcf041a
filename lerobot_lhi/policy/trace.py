"""Fig. 13-style traces of Algorithm 3 from any run, lerobot-eval included (``--policy.trace_path=out/trace.jsonl``).

A step hook of :class:`~lerobot_lhi.policy.modeling_lhi.LHIPolicy` (``policy.register_step_hook``): one JSON line
per ``select_action`` step, ``{"episode", "t", "p", "k", "k_left", "o_step", "triggered", "recovery"}`` with one
list entry per env. Episodes are numbered from 0 in the order the policy runs them (a step with t = 0 starts one).
"""

from __future__ import annotations

import json
from pathlib import Path


class StepTrace:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.episode = -1

    def __call__(self, t: int, info: dict[str, list]) -> None:
        if t == 0:
            self.episode += 1
        with open(self.path, "a") as fh:
            fh.write(json.dumps({"episode": self.episode, "t": t, **info}) + "\n")
