"""The stages over files on disk, one module each, each with a typed ``main(conf) -> Path`` of what it wrote.

- `run`: ``advo run``, the whole pipeline (RGB -> cached disparity -> AD-VO -> trajectory, cloud).
- `demo`: ``advo demo``, `run` on a synthesized drive with the shipped weights.
- `depth_train`, `depth_predict`, `depth_eval`: ``advo depth train | predict | eval``.
- `vo_train`, `vo_run`: ``advo vo train | run``.
- `evaluate`: ``advo eval``, the KITTI odometry devkit metrics.
- `classical_vo`: ``advo baseline``, the classical VO of `advo.pipeline.classical` on a sequence.
- `export_ply`: ``advo export-ply``, a point cloud (`advo.pipeline.cloud`) from a sequence, a depth source and a trajectory.

The training stages take the run folder as a second argument (``main(conf, out_dir, ...)``): it is not a
key of the config they save. The stages of ``advo synth`` and ``advo cache`` live in their own packages
(`advo.pipeline.synth.main`, `advo.pipeline.cache.main`): each is the writer of its package's file format.
"""
