"""Point clouds: back-project depth of every k-th frame, filter, colour, accumulate, write PLY.

    from advo.pipeline.cloud import CloudConfig, build_cloud, write_cloud
    result = build_cloud(images, poses, K, disparities=disp, baseline=0.54, T_cam_cam0=calib.T_cam_cam0(2))
    write_cloud(result, "out/cloud.ply")

Arrays in, a cloud out: nothing here reads KITTI files. `advo.pipeline.stages.export_ply.main` builds the cloud
from files on disk (what `advo export-ply` runs).
"""
from advo.pipeline.cloud.build import CloudResult, build_cloud, write_cloud
from advo.pipeline.cloud.config import CloudConfig

__all__ = ["CloudConfig", "CloudResult", "build_cloud", "write_cloud"]
