"""`lerobot-lhi <command> [--option=value ...]`: picks the command's module and hands it the rest of argv.

Each command is a draccus-configured ``main()`` in its own module, like LeRobot's ``lerobot-*`` scripts, so
``lerobot-lhi <command> --help`` lists every option with its default.
"""

import importlib
import sys

COMMANDS = {
    "render": ("lerobot_lhi.experiments.render", "write a side-by-side stereo video of an oracle episode (the operator's HMD view)"),
    "record": ("lerobot_lhi.recording.record", "record manual (Algorithm 1) or LHI (Algorithm 2) demonstrations"),
    "label": ("lerobot_lhi.recording.relabel", "add LHI labels to a dataset recorded with lerobot-rollout --strategy.type=dagger"),
    "push": ("lerobot_lhi.recording.hub", "publish a recorded dataset with its card to the Hugging Face Hub"),
    "reproduce": ("lerobot_lhi.experiments.reproduce", "reproduce the paper's Tables 1-4 and Fig. 13 in simulation"),
}


def _usage() -> str:
    lines = ["usage: lerobot-lhi <command> [--option=value ...]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "`lerobot-lhi <command> --help` lists a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        sys.exit(f"lerobot-lhi: unknown command {name!r}\n\n{_usage()}")
    module = importlib.import_module(COMMANDS[name][0])
    sys.argv = [f"lerobot-lhi {name}", *rest]  # draccus parses sys.argv
    module.main()


if __name__ == "__main__":
    main()
