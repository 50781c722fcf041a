"""Files the package ships beside its code: the dataset-card templates (``datasets_cards/``), the lerobot-train
configs (``policies/``) and the env configs (``envs/``).

A wheel carries them as ``lerobot_lhi/<folder>/`` (package data); a source checkout or an editable install reads the
repository's top-level folders. ``lerobot-lhi configs`` prints where they are, for ``--config_path=``.
"""

from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

SHIPPED = ("policies", "envs", "datasets_cards")


def shipped_dir(name: str) -> Path:
    """The folder ``name`` (one of ``SHIPPED``) of this installation."""
    if name not in SHIPPED:
        raise ValueError(f"unknown shipped folder {name!r}: expected one of {SHIPPED}")
    inside = Path(str(resources.files("lerobot_lhi") / name))
    return inside if inside.is_dir() else Path(__file__).resolve().parents[1] / name


def main(argv: list[str] | None = None) -> None:
    """``lerobot-lhi configs``: each shipped folder and its files."""
    if argv := list(sys.argv[1:] if argv is None else argv):
        from lerobot_lhi.errors import UserError

        raise UserError("lerobot-lhi configs", " ".join(argv), "no options")
    for name in SHIPPED:
        folder = shipped_dir(name)
        print(f"{name}: {folder}")
        for f in sorted(
            p.name for p in folder.iterdir() if p.suffix in (".json", ".md") and p.name != "README.md"
        ):
            print(f"  {f}")
