"""Training engine shared by both learning stages (depth and AD-VO).

- `atomic`: write-temp-then-rename for every file a long job produces.
- `checkpoint`: full training state (model, optimiser, scheduler, RNG) saved atomically and loaded
  with ``torch.load(weights_only=True)``.
- `determinism`: seeds and deterministic kernels for exact resume.
- `device`: device choice, AMP autocast/GradScaler, channels_last, CPU threads.
- `distributed`: DistributedDataParallel through torchrun (NCCL on GPU, gloo on CPU).
- `config`: frozen dataclass configs <-> YAML, with command-line overrides.
"""
