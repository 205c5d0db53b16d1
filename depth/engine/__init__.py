"""Training engine shared by both learning stages (depth and AD-VO).

- `atomic`: write-temp-then-rename for every file a long job produces.
- `checkpoint`: full training state (model, optimiser, scheduler, RNG) saved atomically and loaded
  with ``torch.load(weights_only=True)``.
- `determinism`: seeds and deterministic kernels for exact resume.
- `device`: device choice, CPU threads.
- `precision`: the precision policy (fp32 / bf16 / fp16 autocast, channels_last, loss scaling).
- `distributed`: DistributedDataParallel through torchrun (NCCL on GPU, gloo on CPU).
- `config`: frozen dataclass configs <-> YAML, with command-line overrides.
"""
