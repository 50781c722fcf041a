from .hd import *  # noqa: F401,F403
