"""Every place this package reaches into LeRobot's (or torch's) internals, by concern (checked on lerobot
``CHECKED_ON``):

- :mod:`.writing`: the recorder's patches of the dataset it writes (speed, crash safety, Algorithm 2's labels);
- :mod:`.reading`: the two opt-in reading patches, for every dataset of a process that asks for them;
- :mod:`.hooks`: the private hooks the policy overrides, and private queries of torch and LeRobot's policies.

Each patch says what it fixes and what it touches; before touching anything it checks that LeRobot still has it in
the shape the patch was written for (:func:`require`), and raises :class:`LeRobotChanged` naming the patch
otherwise (a newer LeRobot must fail loudly here, never record a subtly broken dataset). Each also names the
upstream change that would retire it ("Retired by"), and tests/test_compat_upstream.py holds, for each, the
LeRobot behaviour it works around: when that test fails, LeRobot no longer needs the patch. tests/test_lerobot_compat.py
shows each patch's effect.
"""

from __future__ import annotations

import inspect
from importlib.metadata import version

CHECKED_ON = ("0.6.1",)


class LeRobotChanged(RuntimeError):
    """LeRobot no longer has what a patch of this module relies on."""


def require(patch: str, owner, attr: str, params: tuple[str, ...]):
    """``owner.attr`` as the patch expects it: present, callable, with exactly these parameter names."""
    fn = getattr(owner, attr, None)
    where = f"{getattr(owner, '__name__', type(owner).__name__)}.{attr}"
    if not callable(fn):
        found = "is missing"
    else:
        names = tuple(p for p in inspect.signature(fn).parameters if p != "self")
        if names == params:
            return fn
        found = f"now takes ({', '.join(names)}), the patch was written for ({', '.join(params)})"
    raise LeRobotChanged(
        f"lerobot_compat.{patch}: {where} {found} in lerobot {version('lerobot')} (checked on {', '.join(CHECKED_ON)}). "
        "Re-check the patch against this LeRobot (see lerobot_lhi/lerobot_compat/) or pin lerobot."
    )
