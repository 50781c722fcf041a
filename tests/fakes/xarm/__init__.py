from .wrapper import XArmAPI  # noqa: F401
