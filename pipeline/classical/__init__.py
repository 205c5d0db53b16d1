"""Classical monocular VO (``advo baseline``), VISO2-M's role in the paper: feature tracks -> essential matrix -> pose.

Per frame pair (i, i+1) of one camera:
1. Shi-Tomasi corners (cv2.goodFeaturesToTrack) tracked by pyramidal Lucas-Kanade
   (cv2.calcOpticalFlowPyrLK) forward and backward; a track survives when it returns to within
   ``fb_max_error`` px of where it started. When fewer than ``min_tracks`` survive, new corners are
   detected away from the surviving ones.
2. Median flow below ``min_flow`` px: the camera stands still (identity motion, no RANSAC on noise).
3. Essential matrix with RANSAC (cv2.findEssentialMat, 5-point; by default OpenCV's USAC_ACCURATE,
   RANSAC with local optimisation, which reads rotations far better than plain RANSAC), pose by cv2.recoverPose (the cheirality check picks R, t), refined on the
   inliers with a forward-motion prior (`refine_forward`: resolves the rotation-translation ambiguity
   of turns); fewer than ``min_inliers`` inliers = a failed frame: the last
   motion is held (one row per frame always) and counted.
4. Chaining with vo.geometry (paper Eq. 3). Each step is a unit translation, then scaled:

- ``scale="gt"`` ("scale from GT position range", as the paper treats VISO2-M): the unit-step
  trajectory is multiplied by ONE global factor s = |extent(GT)| / |extent(estimate)|, where
  extent = max - min of the camera positions per axis over the whole sequence (the diagonal of the
  bounding box). Only the size of the ground truth's range is used, no per-frame distances and no
  rotation alignment, so speed changes are not recovered: that is the method's weakness the
  benchmark shows.
- ``scale="disparity"`` (no ground truth): every step's inlier tracks are triangulated with the unit
  translation (cv2.triangulatePoints); the metric depth at the same pixels of frame i, from the cached
  disparity (depth = (fx / W) * baseline / disparity) or the synthetic world's exact depth
  (``oracle``), divided by the triangulated depth gives one ratio per point; the step's scale is the
  median ratio (points with depth in [min_depth, max_depth] and at least ``min_parallax_deg`` of
  triangulation angle; fewer than ``min_scale_points``: the previous scale is held, and counted).
- ``scale="ground"`` (no ground truth, no depth net): the camera's known height over the road
  (``ground.camera_height``) over the road plane's distance in units of the step, the plane whose
  homography carries the road ahead of frame i onto frame i+1 (`ground`); a running median over a few
  pairs, and pairs that see no road plane take their neighbours' (`scale.ground_step_lengths`).

Results are poses of camera 0 (KITTI convention, T_w_cam0, world = first camera-0 frame): the motion
of camera ``cam`` is conjugated by the calibration's extrinsic T_cam_cam0 after scaling.

Pure: arrays in, poses out; nothing here reads files or imports another room of `pipeline` (camera
maths from `advo.depth.rig`, chaining from `advo.vo.geometry`). Modules: `config` (`ClassicalVOConfig`,
`TrackerConfig`), `tracking` (`Tracker`), `two_view` (one frame pair: `two_view`, `refine_forward`),
`scale` (`step_scale`, `gt_range_scale`, `sample_depth`, `ground_scales`), `ground` (the road plane of one frame pair:
`fit_road_plane`, `road_distance`), `odometry` (`classical_vo`, the whole
method), `fallback` (`advo run --rotation-fallback classical`: AD-VO's motions combined with the tracker's; its
config in `fallback_config`, what it tracks in `fallback_tracking`, the pure combine in `fallback_combine`),
`background` (the tracker in a worker thread), `least_squares` (the small Levenberg-Marquardt and Huber weights the
refinement uses). The stage over files on disk is `advo.pipeline.stages.classical_vo`.
"""
