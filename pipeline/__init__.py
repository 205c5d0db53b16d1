"""advo pipeline: files, KITTI layouts, the synthetic world, caches, point clouds, stages and the CLI."""
__version__ = "0.1.0"
