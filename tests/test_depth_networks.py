"""Disparity networks: shapes and ranges, torchvision-compatible ResNets, encoder weights, the predictor."""
import pytest
import torch

from advo.depth.engine.checkpoint import save_checkpoint
from advo.depth.engine.config import to_dict
from advo.depth.errors import InputError
from advo.depth.inference import DisparityPredictor
from advo.depth.networks import DepthNet, DepthNetConfig, build_model
from advo.depth.networks.encoders import ResNetEncoder


@pytest.mark.parametrize("encoder", ["vgg", "resnet18", "lite"])
def test_four_scales_of_two_channel_disparity_in_range(encoder):
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(encoder=encoder)).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, 40, 72))  # not a multiple of any encoder's stride
    assert [tuple(o.shape) for o in out] == [(2, 2, 40, 72), (2, 2, 20, 36), (2, 2, 10, 18), (2, 2, 5, 9)]
    for o in out:
        assert torch.isfinite(o).all() and float(o.min()) > 0 and float(o.max()) < 0.3


def test_resnets_have_torchvisions_parameters():
    # torchvision resnet18 / resnet50 have 11,689,512 / 25,557,032 parameters, of which fc holds 513,000 / 2,049,000.
    counts = {depth: sum(p.numel() for p in ResNetEncoder(depth).parameters()) for depth in (18, 50)}
    assert counts == {18: 11_689_512 - 513_000, 50: 25_557_032 - 2_049_000}
    state = ResNetEncoder(50).state_dict()
    assert tuple(state["layer4.2.conv3.weight"].shape) == (2048, 512, 1, 1)
    assert tuple(state["layer1.0.downsample.0.weight"].shape) == (256, 64, 1, 1)
    assert "bn1.running_mean" in state and "mean" not in state  # normalisation constants are not weights


def test_user_supplied_encoder_weights_load(tmp_path):
    source = ResNetEncoder(18)
    state = {f"module.{k}": v for k, v in source.state_dict().items()}
    state["fc.weight"] = torch.zeros(1000, 512)  # a torchvision classifier head is ignored
    torch.save({"state_dict": state}, tmp_path / "r18.pth")
    model = build_model(DepthNetConfig(encoder="resnet18", encoder_weights=str(tmp_path / "r18.pth")))
    for key, value in source.state_dict().items():
        assert torch.equal(model.encoder.state_dict()[key], value)
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7)}, tmp_path / "partial.pth")
    with pytest.raises(InputError, match="missing"):
        build_model(DepthNetConfig(encoder="resnet18", encoder_weights=str(tmp_path / "partial.pth")))
    (tmp_path / "junk.pth").write_text("not torch")
    with pytest.raises(InputError, match="junk.pth"):
        build_model(DepthNetConfig(encoder="resnet18", encoder_weights=str(tmp_path / "junk.pth")))


def test_bad_model_config_is_an_input_error():
    with pytest.raises(InputError, match="encoder"):
        DepthNetConfig(encoder="vgg19")
    with pytest.raises(InputError, match="init_disparity"):
        DepthNetConfig(init_disparity=0.3)  # must lie below max_disparity (sigmoid^-1 of 1 is infinite)


@pytest.mark.parametrize("init", [0.03, 0.15])
def test_heads_start_at_the_configured_disparity(init):
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(encoder="lite", init_disparity=init)).eval()
    with torch.no_grad():
        for head in net.decoder.disp_heads[:4]:
            head.weight.zero_()  # only the bias is left: 0.3 * sigmoid(bias) must be the starting disparity
        out = net(torch.rand(1, 3, 32, 64))
    for o in out:
        assert torch.allclose(o, torch.full_like(o, init), atol=1e-6)


def test_predictor_rebuilds_from_checkpoint(tmp_path):
    torch.manual_seed(0)
    conf = DepthNetConfig(encoder="lite")
    net = DepthNet(conf).eval()
    path = save_checkpoint(tmp_path / "model.pt", {"kind": "depth", "model_config": to_dict(conf),
                                                   "input_size": [64, 32], "model": net.state_dict(), "meta": {"baseline_m": 0.54}})
    predictor = DisparityPredictor.from_checkpoint(path, device="cpu", post_process=False, precision="fp32")  # exact reference
    assert predictor.input_size == (64, 32) and predictor.meta == {"baseline_m": 0.54}
    images = torch.rand(3, 3, 50, 100)
    disp = predictor.predict(images)
    assert disp.shape == (3, 1, 32, 64)
    with torch.no_grad():
        expected = net(torch.nn.functional.interpolate(images, size=(32, 64), mode="bilinear", antialias=True))[0][:, :1]
    torch.testing.assert_close(disp, expected)
    # batched == one by one, and post-processing keeps shape and range
    torch.testing.assert_close(predictor.predict(images[1:2]), disp[1:2], rtol=1e-4, atol=1e-6)
    pp = DisparityPredictor.from_checkpoint(path, device="cpu", post_process=True).predict(images)
    assert pp.shape == (3, 1, 32, 64) and float(pp.min()) > 0 and float(pp.max()) < 0.3
    with pytest.raises(ValueError, match="B,3,H,W"):
        predictor.predict(torch.rand(3, 50, 100))


def test_predictor_rejects_foreign_files(tmp_path):
    (tmp_path / "x.pt").write_bytes(b"\x00junk")
    with pytest.raises(InputError, match="x.pt"):
        DisparityPredictor.from_checkpoint(tmp_path / "x.pt")
    save_checkpoint(tmp_path / "vo.pt", {"kind": "vo"})
    with pytest.raises(InputError, match="expected 'depth'"):
        DisparityPredictor.from_checkpoint(tmp_path / "vo.pt")
    save_checkpoint(tmp_path / "bad.pt", {"kind": "depth", "model_config": {"encoder": "lite"}, "input_size": [64, 32], "model": {}})
    with pytest.raises(InputError, match="does not match"):
        DisparityPredictor.from_checkpoint(tmp_path / "bad.pt")


@pytest.mark.parametrize("encoder", ["resnet18", "resnet50", "lite"])
def test_batchnorm_folding_is_the_same_function(encoder):
    """fold_batchnorm: every BatchNorm of the ResNets folds away, outputs agree in float32, the original is
    untouched; a net in training mode is refused (its BatchNorm would use batch statistics)."""
    from torch import nn

    from advo.depth.networks.fold import fold_batchnorm

    torch.manual_seed(0)
    net = build_model(DepthNetConfig(encoder=encoder), load_encoder_weights=False)
    for m in net.modules():  # statistics and affine maps far from the identity, so folding has work to do
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    with pytest.raises(ValueError, match="eval mode"):
        fold_batchnorm(net)
    net.eval()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    folded = fold_batchnorm(net)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
    bns = sum(isinstance(m, nn.BatchNorm2d) for m in net.modules())
    assert bns == {"resnet18": 20, "resnet50": 53, "lite": 0}[encoder]  # torchvision's counts
    x = torch.rand(2, 3, 64, 128)
    with torch.no_grad():
        for ours, theirs in zip(folded(x), net(x)):
            torch.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-5)
    assert all(torch.equal(v, net.state_dict()[k]) for k, v in before.items())
