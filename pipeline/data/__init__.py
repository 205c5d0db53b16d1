"""Files the user gives and where results go: KITTI layouts, calibrations, inputs, ground truth, paths.

- `kitti`: KITTI sequences on disk (odometry and raw layouts) behind one `Sequence`; `CameraImages`.
- `calib`: KITTI's rectified calibration (`Calib`) and the parsers of its files.
- `frames`: the one listing of a folder's image files in frame order (`list_frames`).
- `inputs`: what `advo run` accepts (a KITTI sequence, a folder of images, a video) as one `Sequence`.
- `video`: a video's frames decoded once into a folder, keyed by the video's `fingerprint`.
- `quality`: one-line warnings about weak inputs (tiny, blank, noise, 12-bit data in 16-bit files).
- `depth_gt`: ground-truth depth for `advo depth eval` (velodyne scans, KITTI 2015 disparities).
- `stereo_pairs`: the stereo-pair Dataset the depth network trains on.
- `sizes`: image sizes as users type them (standard library only).
- `outputs`: output paths checked before any work.

Nothing here imports another room of `pipeline`; this face imports nothing, so the CLI can use
`sizes` and `outputs` before ``--help``.
"""
