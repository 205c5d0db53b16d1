#!/usr/bin/env bash
# GPU benchmark of stage one (never run by CI; at most 8 minutes): CUDA training steps/s in fp16 AMP,
# bf16 autocast and fp32, fp16/bf16-vs-fp32 loss agreement from identical weights, inference frames/s
# per precision at 640x192 and 512x256 (all through `advo.depth.engine.precision`, as the trainers use it).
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
from advo.depth.engine.precision import Precision
from advo.depth.losses.total import monodepth_loss
from advo.depth.networks import DepthNet, DepthNetConfig
from advo.depth.inference import DisparityPredictor

DRY = os.environ.get("BENCH_GPU_DRY") == "1"
if not DRY:
    assert torch.cuda.is_available(), "no CUDA device"
dev = torch.device("cpu" if DRY else "cuda")
sync = (lambda: None) if DRY else torch.cuda.synchronize
S = 8 if DRY else 1  # toy sizes in a dry run
STEPS = 2 if DRY else 30
torch.backends.cudnn.benchmark = True
out = {"device": "cpu (dry run)" if DRY else torch.cuda.get_device_name(0), "torch": torch.__version__, "train": {}, "vs_fp32": {}, "inference": {}}
# fp16 AMP needs CUDA; a dry run on the CPU checks bf16 and fp32 only.
MODES = ("bf16", "fp32") if DRY else ("fp16", "bf16", "fp32")
def policy(name):
    return Precision(name, dev.type)

def pair(batch, h, w, shift=8, seed=0):
    g = torch.Generator(device="cpu").manual_seed(seed)
    left = torch.rand(batch, 3, h, w + shift, generator=g)
    return left[..., shift:].contiguous().to(dev), left[..., :-shift].contiguous().to(dev)

def train_rate(encoder, w, h, batch, mode, steps=STEPS):
    torch.manual_seed(0)
    prec = policy(mode)
    model = prec.to_memory_format(DepthNet(DepthNetConfig(encoder=encoder)).to(dev))
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    scaler = prec.grad_scaler()
    left, right = pair(batch, h, w)
    def step():
        with prec.autocast():
            disps = model(prec.to_memory_format(left))
        loss, _ = monodepth_loss(left, right, disps)
        opt.zero_grad(set_to_none=True); scaler.scale(loss).backward(); scaler.step(opt); scaler.update()
        return loss
    for _ in range(2 if DRY else 5): step()
    sync(); t = time.perf_counter()
    for _ in range(steps): loss = step()
    sync()
    return steps / (time.perf_counter() - t), float(loss)

for encoder, (w, h) in (("vgg", (512, 256)), ("resnet50", (512, 256)), ("resnet18", (640, 192))):
    for mode in MODES:
        sps, _ = train_rate(encoder, w // S, h // S, 8, mode)
        out["train"][f"{encoder}_{w}x{h}_b8_{mode}"] = {"steps_per_s": sps, "images_per_s": 8 * sps}
        print(encoder, w, h, mode, f"{sps:.2f} steps/s", flush=True)

# fp16 / bf16 vs fp32: same weights and batch; forward loss, then 50 training steps each.
for encoder in ("vgg", "resnet18"):
    torch.manual_seed(0)
    init = DepthNet(DepthNetConfig(encoder=encoder)).state_dict()
    left, right = pair(8, 256 // S, 512 // S, seed=1)
    curves = {}
    for mode in MODES:
        prec = policy(mode)
        model = DepthNet(DepthNetConfig(encoder=encoder)).to(dev); model.load_state_dict(init)
        opt = torch.optim.Adam(model.parameters(), 1e-4); scaler = prec.grad_scaler(); losses = []
        for _ in range(3 if DRY else 50):
            with prec.autocast():
                disps = model(left)
            loss, _ = monodepth_loss(left, right, disps)
            opt.zero_grad(set_to_none=True); scaler.scale(loss).backward(); scaler.step(opt); scaler.update()
            losses.append(float(loss))
        curves[mode] = losses
    for mode in MODES[:-1]:
        rel0 = abs(curves[mode][0] - curves["fp32"][0]) / curves["fp32"][0]
        rel_end = abs(curves[mode][-1] - curves["fp32"][-1]) / curves["fp32"][-1]
        out["vs_fp32"][f"{encoder}_{mode}"] = {"first_loss_rel_diff": rel0, "loss_after_50_rel_diff": rel_end,
                                               "fp32_first_last": [curves["fp32"][0], curves["fp32"][-1]],
                                               f"{mode}_first_last": [curves[mode][0], curves[mode][-1]]}
        print(encoder, f"{mode} vs fp32: first loss rel diff {rel0:.2e}, after 50 steps {rel_end:.2e}", flush=True)

# Inference through the public predictor (its precision policy, channels_last on CUDA, inference_mode).
for encoder, mode in ((e, m) for e in ("vgg", "resnet18", "resnet50", "lite") for m in MODES):
    for (w, h) in ((640, 192), (512, 256)):
        torch.manual_seed(0)
        pred = DisparityPredictor(DepthNet(DepthNetConfig(encoder=encoder)), (w // S, h // S), dev, post_process=False,
                                  precision=policy(mode))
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
                out["inference"][f"{encoder}_{w}x{h}_b{batch}{'_pp' if pp else ''}_{mode}"] = fps
                print(encoder, mode, f"{w}x{h}", f"batch {batch}", "pp" if pp else "", f"{fps:.0f} fps", flush=True)

json.dump(out, open(sys.argv[1], "w"), indent=2)
print("wrote", sys.argv[1])
PYEOF
