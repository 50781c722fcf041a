"""`lerobot-lhi [--debug] <command> [--option=value ...]`: picks the command's module and runs its ``main(argv)``.

Each command is a draccus-configured ``main(argv)`` over a library function, like LeRobot's ``lerobot-*`` scripts,
so ``lerobot-lhi <command> --help`` lists every option with its default. A user's mistake (a bad flag value, a
broken file) prints one line, ``lerobot-lhi <command>: error: ...``, and exits 2; ``--debug`` (or
``LEROBOT_LHI_DEBUG=1``) shows its traceback too. A bug always shows its traceback.
"""

import importlib
import sys

from lerobot_lhi.errors import run_main

COMMANDS = {
    "render": (
        "lerobot_lhi.experiments.render",
        "write a side-by-side stereo video of an oracle episode (the operator's HMD view)",
    ),
    "record": (
        "lerobot_lhi.recording.record",
        "record manual (Algorithm 1) or LHI (Algorithm 2) demonstrations",
    ),
    "label": (
        "lerobot_lhi.recording.relabel",
        "add LHI labels to a dataset recorded with lerobot-rollout --strategy.type=dagger",
    ),
    "push": ("lerobot_lhi.recording.hub", "publish a recorded dataset with its card to the Hugging Face Hub"),
    "validate": (
        "lerobot_lhi.policy.validate",
        "score a training run's checkpoints on held-out episodes, keep the best",
    ),
    "reproduce": (
        "lerobot_lhi.experiments.reproduce",
        "reproduce the paper's Tables 1-4 and Fig. 13 in simulation",
    ),
    "robustness": (
        "lerobot_lhi.experiments.robustness",
        "measure policies under the perturbation factors: paired drops from nominal per factor and level",
    ),
    "configs": (
        "lerobot_lhi.shipped",
        "print where the lerobot-train and env configs (policies/, envs/) are installed",
    ),
}


def _usage() -> str:
    lines = ["usage: lerobot-lhi [--debug] <command> [--option=value ...]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += [
        "",
        "`lerobot-lhi <command> --help` lists a command's options.",
        "--debug (or LEROBOT_LHI_DEBUG=1): show the traceback of a user error too.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """The console script. Returns None: the installed script exits with ``main()``'s return value."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = bool(argv) and argv[0] == "--debug"
    argv = argv[debug:]
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(
            f"lerobot-lhi: error: unknown command {name!r}; expected one of {', '.join(COMMANDS)}\n\n{_usage()}",
            file=sys.stderr,
        )
        sys.exit(2)
    module = importlib.import_module(COMMANDS[name][0])
    run_main(f"lerobot-lhi {name}", module.main, rest, debug=debug)


if __name__ == "__main__":
    main()
