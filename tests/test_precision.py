"""The precision policy (`advo.depth.engine.precision`): resolution, bf16 against fp32 for every net, training
in bf16, what runs record, and caches of different precision kept apart."""
import dataclasses
import json

import numpy as np
import pytest
import torch

import _vo_world as world
from _stereo import ShiftedTextures
from _synth_short import SEQ, synth_short
from advo.depth.engine.checkpoint import load_checkpoint
from advo.depth.engine.precision import INFERENCE_PRECISIONS, PRECISIONS, Precision, cpu_flags, cpu_has_fast_bf16, has_fast_bf16, resolve_precision
from advo.depth.errors import InputError
from advo.depth.inference import DisparityPredictor
from advo.depth.networks import DepthNet, DepthNetConfig
from advo.depth.train import DepthTrainConfig
from advo.depth.train import train as train_depth
from advo.vo.dataset import TripleDataset
from advo.vo.inference import PosePredictor
from advo.vo.network import VONet, VONetConfig
from advo.vo.sources import ArraySequence
from advo.vo.train import DataConfig, OptimConfig, VOTrainConfig
from advo.vo.train import train as train_vo

CPU = torch.device("cpu")
AMX = {"fpu", "avx512f", "amx_bf16", "amx_tile"}
AVX512_BF16 = {"fpu", "avx512f", "avx512_bf16"}
PLAIN = {"fpu", "sse2", "avx2"}
needs_mkldnn = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="torch built without oneDNN")


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    return synth_short(tmp_path_factory)


# ------------------------------------------------------------------------------------------ resolution
@needs_mkldnn
@pytest.mark.parametrize("flags, want", [(AMX, "bf16"), (AVX512_BF16, "bf16"), (PLAIN, "fp32"), (set(), "fp32")])
def test_auto_is_bf16_exactly_on_cpus_that_report_the_flags(flags, want):
    assert resolve_precision("auto", CPU, flags=flags).name == want
    assert cpu_has_fast_bf16(flags) == (want == "bf16")
    assert has_fast_bf16(CPU, flags) == (want == "bf16")


def test_auto_on_cuda_is_fp16_amp_and_explicit_choices_are_kept():
    assert resolve_precision("auto", torch.device("cuda")).name == "fp16"  # only the device type is read
    assert resolve_precision("fp32", CPU, flags=AMX).name == "fp32"
    assert resolve_precision("bf16", CPU, flags=AMX).name == "bf16"


def test_bad_choices_are_one_line_input_errors():
    with pytest.raises(InputError, match="fp16 needs a CUDA device"):
        resolve_precision("fp16", CPU)
    with pytest.raises(InputError, match="choose one of auto, fp32, bf16, fp16$"):
        resolve_precision("int4", CPU)
    with pytest.raises(InputError, match="choose one of auto, fp32, bf16, fp16, int8$"):
        resolve_precision("int4", CPU, inference=True)
    with pytest.raises(InputError, match="precision"):
        VOTrainConfig(precision="half")
    with pytest.raises(InputError, match="precision"):
        DepthTrainConfig(precision="half")


def test_cpu_flags_are_read_from_the_flags_line(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: X\nflags\t\t: fpu sse2 amx_bf16 avx512_bf16\n\nprocessor\t: 1\n")
    assert cpu_flags(info) == {"fpu", "sse2", "amx_bf16", "avx512_bf16"}
    assert cpu_flags(tmp_path / "missing") == set()


def test_policy_details_channels_last_and_loss_scaling():
    bf16, fp32 = Precision("bf16", "cpu"), Precision("fp32", "cpu", channels_last=False)
    assert bf16.uses_channels_last and not fp32.uses_channels_last
    assert not Precision("bf16", "cpu", channels_last=False).uses_channels_last
    assert Precision("fp16", "cuda").grad_scaling and not Precision("bf16", "cuda").grad_scaling
    x = torch.zeros(2, 3, 8, 8)
    assert bf16.to_memory_format(x).is_contiguous(memory_format=torch.channels_last)
    assert fp32.to_memory_format(x).is_contiguous()
    with bf16.autocast():
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.bfloat16
    with fp32.autocast():
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.float32


def test_inference_copies_run_bf16_as_a_whole_and_leave_the_callers_net_alone():
    """bf16 inference casts the predictor's (folded) copy to bfloat16 without autocast; fp32 and fp16 keep
    their dtype (fp16 keeps autocast). The caller's net stays float32 with its BatchNorms."""
    bf16, fp32, fp16 = Precision("bf16", "cpu"), Precision("fp32", "cpu"), Precision("fp16", "cuda")
    assert bf16.inference_dtype == torch.bfloat16 and fp32.inference_dtype is None and fp16.inference_dtype is None
    x = bf16.inference_input(torch.zeros(2, 3, 8, 8))
    assert x.dtype == torch.bfloat16 and x.is_contiguous(memory_format=torch.channels_last)
    assert fp32.inference_input(torch.zeros(2, 3, 8, 8)).dtype == torch.float32
    with bf16.inference_autocast():  # no autocast around a whole-bf16 net: float32 ops stay float32
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.float32
    assert isinstance(fp16.inference_autocast(), torch.autocast)  # fp16 nets stay float32 inside autocast
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(encoder="resnet18"))
    predictor = DisparityPredictor(net, (64, 32), "cpu", post_process=False, precision=bf16)
    assert {p.dtype for p in predictor.model.parameters()} == {torch.bfloat16}
    assert {p.dtype for p in net.parameters()} == {torch.float32} and any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    disp = predictor.predict(torch.rand(1, 3, 32, 64))
    assert disp.dtype == torch.float32 and disp.shape == (1, 1, 32, 64) and torch.isfinite(disp).all()
    plain = DisparityPredictor(net, (64, 32), "cpu", post_process=False, precision=fp32)
    assert {p.dtype for p in plain.model.parameters()} == {torch.float32}


def test_the_cli_offers_the_policys_names():
    from advo.pipeline.commands.common import PRECISIONS as CLI_NAMES

    assert CLI_NAMES == INFERENCE_PRECISIONS


# ------------------------------------------------------------------------- bf16 against fp32, per net
def _frames(root, n=2):
    import cv2

    paths = [root / "sequences" / SEQ / "image_2" / f"{i:06d}.png" for i in range(n)]
    rgb = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths]
    return torch.from_numpy(np.stack(rgb)).permute(0, 3, 1, 2).float() / 255


@needs_mkldnn
@pytest.mark.parametrize("encoder", ["shipped", "lite", "vgg", "resnet18", "resnet50"])
def test_depth_nets_agree_in_bf16_and_fp32_on_a_synthetic_frame(synth_root, encoder):
    """bf16 changes the bits (autocast is on) but not the disparity: median relative difference under 2 %,
    99th percentile under 4 % (bf16 keeps 8 significant bits, 0.4 % per rounding, over tens of layers;
    measured here: shipped lite net 0.3 % / 1.1 %, random-init nets up to 1.1 % / 1.4 %)."""
    from advo.pipeline.weights import shipped

    images = _frames(synth_root)
    if encoder == "shipped":
        pair = [DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", post_process=True, precision=p) for p in ("fp32", "bf16")]
    else:
        torch.manual_seed(0)
        net = DepthNet(DepthNetConfig(encoder=encoder))
        pair = [DisparityPredictor(net, (160, 48), "cpu", post_process=False, precision=p) for p in ("fp32", "bf16")]
    fp32, bf16 = (p.predict(images) for p in pair)
    assert bf16.dtype == torch.float32 and bf16.shape == fp32.shape and torch.isfinite(bf16).all()
    assert not torch.equal(fp32, bf16)
    rel = ((bf16 - fp32).abs() / fp32.abs()).flatten()
    assert float(rel.median()) < 0.02 and float(rel.quantile(0.99)) < 0.04, (float(rel.median()), float(rel.quantile(0.99)))


@needs_mkldnn
def test_shipped_ad_vo_motions_agree_in_bf16_and_fp32_on_exact_disparity(synth_root):
    from advo.pipeline.sources.oracle import OracleDisparity
    from advo.pipeline.weights import shipped

    seq = OracleDisparity(synth_root).sequence(SEQ)
    runs = {p: PosePredictor.from_checkpoint(shipped("vo.pt"), "cpu", precision=p).relative_motions(seq, batch_size=4)
            for p in ("fp32", "bf16")}
    (e32, t32), (e16, t16) = runs["fp32"], runs["bf16"]
    assert not np.array_equal(t32, t16)
    step = np.linalg.norm(t32, axis=1)
    assert step.min() > 0.3  # a moving car: the tolerance below is relative to real motion
    assert np.abs(t16 - t32).max() < 0.03 * step.max()  # within 3 % of the frame step
    assert np.abs(e16 - e32).max() < 2e-3  # radians (0.11 deg)


@needs_mkldnn
@pytest.mark.parametrize("kind", ["rgb", "flow"])
def test_rgb_and_flow_nets_agree_in_bf16_and_fp32(kind):
    torch.manual_seed(0)
    net = VONet(VONetConfig(input=kind, attention=False, input_size=(160, 48)))
    c = net.config.in_channels
    a, b = torch.rand(3, c, 48, 160), torch.rand(3, c, 48, 160)
    out = {}
    for p in ("fp32", "bf16"):
        pred = PosePredictor(net, "cpu", precision=p)
        out[p] = pred.predict_pairs(a, b) if net.config.siamese else pred.predict_pairs(a)
    for x32, x16 in zip(out["fp32"], out["bf16"]):
        assert x16.dtype == torch.float32 and not torch.equal(x32, x16)
        assert float((x16 - x32).abs().max()) < 0.02 * float(x32.abs().max()) + 1e-4


# ------------------------------------------------------------------------------------ training in bf16
@needs_mkldnn
def test_a_short_bf16_depth_run_lowers_the_loss_like_fp32_and_records_bf16(tmp_path):
    base = DepthTrainConfig(model=DepthNetConfig(encoder="lite"), width=64, height=32, epochs=4, batch_size=4,
                            lr=1e-3, num_workers=0, device="cpu", seed=5)
    histories = {}
    for p in ("fp32", "bf16"):
        model = train_depth(dataclasses.replace(base, precision=p), ShiftedTextures(n=8, shift=3, seed=11), tmp_path / p)
        state = load_checkpoint(model, kind="depth")
        assert state["config"]["precision"] == p
        histories[p] = [r["total"] for r in state["history"]]
    for p, losses in histories.items():
        assert losses[-1] < 0.9 * losses[0], (p, losses)
    assert histories["bf16"][-1] == pytest.approx(histories["fp32"][-1], rel=0.1)


def _triples():
    disparity, poses = world.sequence(12, (64, 24), seed=3)
    return TripleDataset(ArraySequence(disparity), poses, True, (64, 24))


SMALL_NET = VONetConfig(input="disparity", attention=True, input_size=(64, 24), feature_channels=(8, 16, 32, 32),
                        attention_channels=(8, 8, 8), head_channels=32, head_hidden=64, head_pool=(1, 3))


def _vo_conf(**kw):
    return VOTrainConfig(**{**dict(net=SMALL_NET, epochs=6, batch_size=4, optim=OptimConfig(lr=3e-3),
                                   data=DataConfig(num_workers=0), log_every=1000, device="cpu"), **kw})


@needs_mkldnn
def test_a_short_bf16_vo_run_lowers_the_loss_like_fp32(tmp_path):
    finals = {}
    for p in ("fp32", "bf16"):
        train_vo(_vo_conf(precision=p), _triples(), tmp_path / p)
        log = [json.loads(line) for line in (tmp_path / p / "metrics.jsonl").read_text().splitlines()]
        losses = [r["train_loss"] for r in log if "train_loss" in r]
        assert losses[-1] < 0.7 * losses[0], (p, losses)
        finals[p] = losses[-1]
        assert load_checkpoint(tmp_path / p / "model.pt", kind="vo")["config"]["precision"] == p
    assert finals["bf16"] == pytest.approx(finals["fp32"], rel=0.25)


def test_auto_is_saved_resolved_and_a_resume_in_another_precision_is_refused(tmp_path):
    train_vo(_vo_conf(epochs=2), _triples(), tmp_path / "run", max_steps=2)
    resolved = resolve_precision("auto", CPU).name
    saved = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt", kind="vo")["config"]["precision"]
    assert saved == resolved and "precision: " + resolved in (tmp_path / "run" / "config.yaml").read_text()
    other = "fp32" if resolved == "bf16" else "bf16"
    with pytest.raises(InputError, match="precision"):
        train_vo(_vo_conf(epochs=2, precision=other), _triples(), tmp_path / "run", resume=True)
    train_vo(_vo_conf(epochs=2), _triples(), tmp_path / "run", resume=True)  # auto resolves the same: allowed


@needs_mkldnn
def test_caches_of_different_precision_never_mix(synth_root, tmp_path):
    from advo.pipeline.cache import CacheConfig, DisparityCache
    from advo.pipeline.cache import main as cache_main
    from advo.pipeline.weights import shipped

    dirs = {p: cache_main(CacheConfig(ckpt=str(shipped("depth.pt")), data=str(synth_root), seqs=(SEQ,), out=str(tmp_path),
                                      workers=0, batch_size=6, precision=p)) for p in ("fp32", "bf16")}
    assert dirs["fp32"] != dirs["bf16"] and dirs["bf16"].name.endswith("-pp-bf16") and dirs["fp32"].name.endswith("-pp-fp32")
    frames = {}
    for p, folder in dirs.items():
        manifest = json.loads((folder / SEQ / "manifest.json").read_text())
        assert manifest["precision"] == p and json.loads((folder / "cache.json").read_text())["precision"] == p
        frames[p] = DisparityCache(folder).sequence(SEQ)[:]
    assert not np.array_equal(frames["fp32"], frames["bf16"])
    np.testing.assert_allclose(frames["bf16"], frames["fp32"], rtol=0.05)
