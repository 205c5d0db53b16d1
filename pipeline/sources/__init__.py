"""The VO inputs: per-frame streams the AD-VO nets read (`advo.vo.sources` protocols), and which one a net reads.

- `vo_inputs`: `VOInputs` (where the inputs are) and `open_frames` (the stream a net of each input
  kind reads), ground-truth poses and timestamps of a sequence.
- `stream`: `SequenceStream`, the base of the streams over one camera of a KITTI-layout sequence.
- `oracle`: the synthetic world's exact depth as disparity (the upper bound).
- `images`: RGB frames and Farneback optical flow (the RGB-VO and Flow-VO rows).
- `live`: disparities computed on demand by the depth network, with the cache's interface.
The disparity cache's own reader is `advo.pipeline.cache.DisparityCache`.
"""
