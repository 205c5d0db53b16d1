"""Stage three: AD-VO, frame-to-frame odometry from attentive disparity maps (pure learning package).

Also the pose geometry (paper Eq. 1 and 3, Euler angles), KITTI/TUM pose files and the KITTI odometry
devkit metrics. Nothing here imports `pipeline`; the shared training engine lives in `advo.depth.engine`.
"""
