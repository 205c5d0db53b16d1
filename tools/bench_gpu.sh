#!/usr/bin/env bash
# GPU benchmark of stage one (never run by CI; at most 8 minutes): CUDA training steps/s with AMP and
# fp32, AMP-vs-fp32 loss agreement from identical weights, inference frames/s at 640x192 and 512x256.
# Usage: bash tools/bench_gpu.sh [OUT_JSON]   (writes bench-out/bench_gpu.json by default)
# BENCH_GPU_DRY=1 runs the same code on the CPU at toy sizes, to check the script without a GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
OUT=${1:-bench-out/bench_gpu.json}
mkdir -p "$(dirname "$OUT")"
timeout 480 "$PY" - "$OUT" <<'PYEOF'
import json, os, sys, time
import torch
from depth.engine.device import autocast, grad_scaler
from depth.losses.total import monodepth_loss
from depth.networks import DepthNet, DepthNetConfig
from depth.inference import DisparityPredictor

DRY = os.environ.get("BENCH_GPU_DRY") == "1"
if not DRY:
    assert torch.cuda.is_available(), "no CUDA device"
dev = torch.device("cpu" if DRY else "cuda")
sync = (lambda: None) if DRY else torch.cuda.synchronize
S = 8 if DRY else 1  # toy sizes in a dry run
STEPS = 2 if DRY else 30
torch.backends.cudnn.benchmark = True
out = {"device": "cpu (dry run)" if DRY else torch.cuda.get_device_name(0), "torch": torch.__version__, "train": {}, "amp_vs_fp32": {}, "inference": {}}

def pair(batch, h, w, shift=8, seed=0):
    g = torch.Generator(device="cpu").manual_seed(seed)
    left = torch.rand(batch, 3, h, w + shift, generator=g)
    return left[..., shift:].contiguous().to(dev), left[..., :-shift].contiguous().to(dev)

def train_rate(encoder, w, h, batch, amp, steps=STEPS):
    torch.manual_seed(0)
    model = DepthNet(DepthNetConfig(encoder=encoder)).to(dev).to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    scaler = grad_scaler(dev, amp)
    left, right = pair(batch, h, w)
    def step():
        with autocast(dev, amp):
            disps = model(left.to(memory_format=torch.channels_last))
        loss, _ = monodepth_loss(left, right, disps)
        opt.zero_grad(set_to_none=True); scaler.scale(loss).backward(); scaler.step(opt); scaler.update()
        return loss
    for _ in range(2 if DRY else 5): step()
    sync(); t = time.perf_counter()
    for _ in range(steps): loss = step()
    sync()
    return steps / (time.perf_counter() - t), float(loss)

for encoder, (w, h) in (("vgg", (512, 256)), ("resnet50", (512, 256)), ("resnet18", (640, 192))):
    for amp in (True, False):
        sps, _ = train_rate(encoder, w // S, h // S, 8, amp)
        out["train"][f"{encoder}_{w}x{h}_b8_{'amp' if amp else 'fp32'}"] = {"steps_per_s": sps, "images_per_s": 8 * sps}
        print(encoder, w, h, "amp" if amp else "fp32", f"{sps:.2f} steps/s", flush=True)

# AMP vs fp32: same weights and batch; forward loss, then 50 training steps each.
for encoder in ("vgg", "resnet18"):
    torch.manual_seed(0)
    init = DepthNet(DepthNetConfig(encoder=encoder)).state_dict()
    left, right = pair(8, 256 // S, 512 // S, seed=1)
    curves = {}
    for amp in (False, True):
        model = DepthNet(DepthNetConfig(encoder=encoder)).to(dev); model.load_state_dict(init)
        opt = torch.optim.Adam(model.parameters(), 1e-4); scaler = grad_scaler(dev, amp); losses = []
        for _ in range(3 if DRY else 50):
            with autocast(dev, amp):
                disps = model(left)
            loss, _ = monodepth_loss(left, right, disps)
            opt.zero_grad(set_to_none=True); scaler.scale(loss).backward(); scaler.step(opt); scaler.update()
            losses.append(float(loss))
        curves["amp" if amp else "fp32"] = losses
    rel0 = abs(curves["amp"][0] - curves["fp32"][0]) / curves["fp32"][0]
    rel_end = abs(curves["amp"][-1] - curves["fp32"][-1]) / curves["fp32"][-1]
    out["amp_vs_fp32"][encoder] = {"first_loss_rel_diff": rel0, "loss_after_50_rel_diff": rel_end,
                                   "fp32_first_last": [curves["fp32"][0], curves["fp32"][-1]], "amp_first_last": [curves["amp"][0], curves["amp"][-1]]}
    print(encoder, f"AMP vs fp32: first loss rel diff {rel0:.2e}, after 50 steps {rel_end:.2e}", flush=True)

# Inference through the public predictor (channels_last on CUDA, inference_mode).
for encoder in ("vgg", "resnet18", "resnet50", "lite"):
    for (w, h) in ((640, 192), (512, 256)):
        torch.manual_seed(0)
        pred = DisparityPredictor(DepthNet(DepthNetConfig(encoder=encoder)), (w // S, h // S), dev, post_process=False)
        for batch in (1, 8):
            for pp in (False, True):
                pred.post_process = pp
                x = torch.rand(batch, 3, h // S, w // S, device=dev)
                for _ in range(5): pred.predict(x)
                sync(); t = time.perf_counter(); n = 0
                while time.perf_counter() - t < (0.1 if DRY else 2.0):
                    pred.predict(x); n += batch
                sync()
                fps = n / (time.perf_counter() - t)
                out["inference"][f"{encoder}_{w}x{h}_b{batch}{'_pp' if pp else ''}"] = fps
                print(encoder, f"{w}x{h}", f"batch {batch}", "pp" if pp else "", f"{fps:.0f} fps", flush=True)

json.dump(out, open(sys.argv[1], "w"), indent=2)
print("wrote", sys.argv[1])
PYEOF
