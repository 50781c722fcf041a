"""Teleoperators: the scene's scripted oracle (``lhi_sim_oracle``) and the Geomagic Touch (``geomagic_touch``)."""

from lerobot_lhi.robots.teleoperators import config_geomagic_touch, config_sim_oracle  # noqa: F401
