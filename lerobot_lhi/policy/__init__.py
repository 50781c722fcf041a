"""The paper's policy (``--policy.type=lhi``): CNN / CNN² extractors, insertion + recovery sub-modules,
two-stage training through lerobot-train and Algorithm 3 at inference."""

from .configuration_lhi import LHIConfig

__all__ = ["LHIConfig"]
