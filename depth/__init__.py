"""Stage one: Godard-style self-supervised stereo disparity network (pure learning package).

`advo.depth.engine` holds the training engine (checkpoints, determinism, devices, DDP, configs) that the
AD-VO stage (`vo`) shares. Nothing here imports `pipeline`.
"""
