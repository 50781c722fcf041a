"""LeRobot robots, teleoperators and cameras of this plugin (registered on import; no SDK is imported here).

- ``--robot.type=lhi_sim_wire``: the bundled MuJoCo scene as a robot (tests and demos without hardware);
- ``--robot.type=lhi_xarm6``: UFactory xArm6 in Cartesian velocity mode (``pip install '.[xarm]'``);
- ``--teleop.type=lhi_sim_oracle``: the scene's scripted oracle; ``--teleop.type=geomagic_touch``: the haptic
  master (``pip install '.[touch]'`` and the OpenHaptics runtime);
- camera ``type: zed_mini``: the ZED mini's UVC side-by-side stream, rectified (OpenCV only, no vendor SDK).

Every robot speaks the Cartesian interface of :mod:`lerobot_lhi.robots.cartesian`. The device class of each
config lives in the module named like the config's without ``config_`` (LeRobot's plugin lookup). The configs
register when ``lerobot_policy_lhi`` (what LeRobot's discovery imports) imports them; only ``lhi_sim_wire`` needs
MuJoCo, so a robot computer without it still gets the hardware types.
"""
