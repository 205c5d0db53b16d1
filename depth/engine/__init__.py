"""The shared base of `depth`, `vo` and `pipeline`: the training and file engine every layer above uses.

It lives under `depth`, the lowest layer, and imports nothing of `vo` or `pipeline`.

- `atomic`: write-temp-then-rename for every file a long job produces.
- `checkpoint`: full training state (model, optimiser, scheduler, RNG) saved atomically and loaded
  with ``torch.load(weights_only=True)``.
- `determinism`: seeds and deterministic kernels for exact resume.
- `device`: device choice, CPU threads.
- `precision`: the precision policy (fp32 / bf16 / fp16 autocast, channels_last, loss scaling).
- `distributed`: DistributedDataParallel through torchrun (NCCL on GPU, gloo on CPU).
- `config`: frozen dataclass configs <-> YAML, with command-line overrides.
- `ranges`: range checks of config values (`check_ranges` in a config's ``__post_init__``).
"""
