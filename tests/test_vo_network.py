"""The AD-VO network: shapes, attention range, gradient paths, layer counts, the shipped variant configs."""
import numpy as np
import pytest
import torch
from torch import nn

from advo.depth.engine.config import resolve_config
from advo.depth.errors import InputError
from advo.vo.network import VONet, VONetConfig, build_net
from advo.vo.objective import model_pairs
from advo.vo.train_config import VOTrainConfig
from advo.vo.variants import VARIANTS, config_path

TINY = dict(input_size=(64, 24), feature_channels=(4, 8, 8, 8), attention_channels=(4, 4, 4), head_channels=8,
            head_hidden=16, head_pool=(1, 3))


def _net(**kw) -> VONet:
    torch.manual_seed(0)
    return VONet(VONetConfig(**{**TINY, **kw}))


def test_shapes_and_attention_range():
    net = _net()
    x = torch.rand(2, 3, 1, 24, 64) * 0.3
    euler, trans = net(x, [(0, 1), (1, 2), (0, 2)])
    assert euler.shape == trans.shape == (2, 3, 3)
    z, att = net.encode(x[:, 0], return_attention=True)
    assert z.shape == (2, 8, 3, 8) and att.shape == (2, 1, 3, 8)
    assert (att > 0).all() and (att < 1).all()
    # Far out-of-range inputs saturate in float32 but never leave [0, 1]; the product is pixel-wise.
    _, att2 = net.encode(x[:, 0] * 500, return_attention=True)
    assert ((att2 >= 0) & (att2 <= 1)).all()
    feats = net.features((x[:, 0] - net.input_offset) * net.input_scale)
    torch.testing.assert_close(z, feats * att)
    # decode of the encoded frames equals forward on the pair.
    e2, t2 = net.decode(net.encode(x[:, 1]), net.encode(x[:, 2]))
    torch.testing.assert_close(e2, euler[:, 1])
    torch.testing.assert_close(t2, trans[:, 1])


def test_pairs_decode_the_named_frames_in_their_order():
    """net(x, pairs) reads pair (i, j) as decode(code of frame i, code of frame j), per sample, in that
    order: checked against the explicit encode/decode of the chosen frames (a swapped or mixed-up index
    gives other numbers), and the two orders of one pair are two different motions."""
    net = _net().eval()
    x = torch.rand(2, 3, 1, 24, 64) * 0.3
    pairs = [(0, 1), (1, 2), (2, 0)]
    with torch.no_grad():
        euler, trans = net(x, pairs)
        for b in range(2):
            codes = net.encode(x[b])
            for p, (i, j) in enumerate(pairs):
                e, t = net.decode(codes[i:i + 1], codes[j:j + 1])
                torch.testing.assert_close(euler[b, p], e[0])
                torch.testing.assert_close(trans[b, p], t[0])
        swapped, _ = net(x, [(1, 0)])
    assert (swapped[:, 0] - euler[:, 0]).abs().max() > 1e-6


def test_gradient_reaches_both_heads_and_both_blocks():
    net = _net()
    x = torch.rand(2, 3, 1, 24, 64) * 0.3
    euler, trans = net(x, [(0, 1), (1, 2)])
    (euler.square().sum() + trans.square().sum()).backward()
    for name in ("features", "attention", "translation", "rotation"):
        grads = [p.grad for p in getattr(net, name).parameters()]
        assert all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name
    # Each head gets gradient only from its own output.
    net.zero_grad()
    _, trans = net(x, [(0, 1)])
    trans.sum().backward()
    assert all(p.grad is None or float(p.grad.abs().sum()) == 0 for p in net.rotation.parameters())
    assert sum(float(p.grad.abs().sum()) for p in net.translation.parameters()) > 0


def _layers(head) -> int:
    return sum(isinstance(m, (nn.Conv2d, nn.Linear)) for m in head.modules())


def test_rotation_block_has_two_more_layers_and_attention_ends_in_sigmoid():
    net = VONet(VONetConfig())
    assert _layers(net.translation) == 4 and _layers(net.rotation) == 6
    assert isinstance(net.attention[-1], nn.Sigmoid)
    relus = [m for m in net.modules() if isinstance(m, nn.ReLU)]
    convs_fcs = [m for m in net.modules() if isinstance(m, (nn.Conv2d, nn.Linear))]
    # Every layer but the attention's last conv (sigmoid) and the two linear outputs is ReLU.
    assert len(relus) == len(convs_fcs) - 3
    assert VONet(VONetConfig(attention=False)).attention is None


def test_without_attention_features_pass_unweighted():
    net = _net(attention=False)
    x = torch.rand(2, 1, 24, 64) * 0.3
    z, att = net.encode(x, return_attention=True)
    assert att is None
    torch.testing.assert_close(z, net.features((x - net.input_offset) * net.input_scale))


def test_flow_net_is_single_stream_and_rgb_has_three_channels():
    flow = _net(input="flow")
    x = torch.randn(2, 3, 2, 24, 64) * 0.02
    euler, trans = flow(x, None)
    assert euler.shape == trans.shape == (2, 3, 3)
    with pytest.raises(ValueError, match="pairs must be None"):
        flow(x, [(0, 1)])
    rgb = _net(input="rgb", attention=False)
    assert rgb(torch.rand(1, 3, 3, 24, 64), [(0, 1)])[0].shape == (1, 1, 3)
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        rgb.encode(torch.rand(1, 1, 24, 64))


def test_normalisation_defaults_and_checkpointed_buffers():
    assert VONetConfig().normalisation == (0.0, 10.0)
    assert VONetConfig(input="rgb").normalisation == (0.5, 4.0)
    assert VONetConfig(input="rgb", input_scale=2.0).normalisation == (0.5, 2.0)
    net = _net(input="rgb")
    state = net.state_dict()
    assert float(state["input_scale"]) == 4.0 and float(state["input_offset"]) == 0.5


def test_bad_net_configs_are_input_errors():
    with pytest.raises(InputError, match="net.input"):
        VONetConfig(input="depth")
    with pytest.raises(InputError, match="input_size"):
        VONetConfig(input_size=(4, 4))
    with pytest.raises(InputError, match="net.norm"):
        VONetConfig(norm="group")  # per-sample statistics would normalise the disparity's scale away


def test_batch_norm_follows_every_hidden_conv_and_keeps_the_layer_table():
    plain, normed = _net(), _net(norm="batch")
    convs = lambda net: [m for m in net.modules() if isinstance(m, nn.Conv2d)]  # noqa: E731
    bns = [m for m in normed.modules() if isinstance(m, nn.BatchNorm2d)]
    assert len(convs(plain)) == len(convs(normed)) == 4 + 4 + 2 + 3  # features, attention, T, R
    assert len(bns) == len(convs(normed)) - 1  # all but the attention's sigmoid conv
    for seq in (normed.features, normed.attention, normed.translation.convs, normed.rotation.convs):
        layers = list(seq)
        for k, m in enumerate(layers):
            if isinstance(m, nn.Conv2d) and not isinstance(layers[k + 1], nn.Sigmoid):
                assert m.bias is None and isinstance(layers[k + 1], nn.BatchNorm2d) and isinstance(layers[k + 2], nn.ReLU)
    assert _layers(normed.translation) == 4 and _layers(normed.rotation) == 6
    # norm none is the layout older checkpoints were saved in: same keys, biases on every conv
    assert all(m.bias is not None for m in convs(plain)) and "features.2.weight" in plain.state_dict()
    assert not any("running_mean" in k for k in plain.state_dict())


def test_batch_norm_net_uses_batch_statistics_in_training_and_running_ones_in_eval():
    net = _net(norm="batch", attention=False)
    x = torch.rand(4, 3, 1, 24, 64) * 0.3
    pairs = ((0, 1), (1, 2), (0, 2))
    net.train()
    net(x, pairs)  # updates the running statistics
    first = next(m for m in net.modules() if isinstance(m, nn.BatchNorm2d))
    assert int(first.num_batches_tracked) == 1 and float(first.running_var.mean()) != 1.0
    net.eval()
    with torch.no_grad():
        alone = net(x[:1], pairs)[1]
        batched = net(x, pairs)[1][:1]
    torch.testing.assert_close(alone, batched)  # eval: a sample's output does not depend on its batch


@pytest.mark.parametrize("name", VARIANTS)
def test_each_shipped_config_loads_and_builds(name):
    conf = resolve_config(VOTrainConfig, config_path(name))
    assert conf.variant == name
    assert conf.alpha == 350.0 and conf.optim.lr == 1e-5 and conf.epochs == 30
    assert conf.optim.lr_step_epochs == 5 and conf.optim.lr_gamma == 0.5
    assert conf.data.train == ("00", "01", "02", "03", "04", "05", "06", "07") and conf.data.test == ("08", "09", "10")
    expected = {"rgb-vo": ("rgb", False, True), "d-vo-noso": ("disparity", False, False), "d-vo-so": ("disparity", False, True),
                "ad-vo": ("disparity", True, True), "flow-vo": ("flow", False, True)}[name]
    assert (conf.net.input, conf.net.attention, conf.skip_ordering) == expected
    net = build_net(conf.net)
    w, h = conf.net.input_size
    k = 3
    x = torch.rand(1, k, conf.net.in_channels, h, w) * 0.1
    euler, trans = net(x, model_pairs(conf.net, conf.skip_ordering))
    assert euler.shape == (1, 3 if conf.skip_ordering else 2, 3)


def test_unknown_config_name_is_an_input_error():
    with pytest.raises(InputError, match="shipped variant"):
        config_path("advo-typo")


def test_a_net_config_with_retired_keys_loads_at_todays_behaviour_only():
    """Checkpoints of nets built while since-removed options existed carry their keys: at today's
    behaviour they are dropped (same net, same outputs); any other value is a one-line InputError."""
    torch.manual_seed(0)
    conf = VONetConfig(**TINY)
    net = VONet(conf).eval()
    from advo.depth.engine.config import to_dict

    old = {**to_dict(conf), "input_transform": "none", "mirror_symmetric": False}
    rebuilt = build_net(old, "old.pt: net config")
    rebuilt.load_state_dict(net.state_dict())
    x = torch.rand(2, 3, 1, 24, 64) * 0.3
    with torch.no_grad():
        assert torch.equal(rebuilt(x, ((0, 1), (1, 2)))[1], net(x, ((0, 1), (1, 2)))[1])
    for key, value in (("input_transform", "sqrt"), ("mirror_symmetric", True)):
        with pytest.raises(InputError, match=f"^old.pt: net config: {key}: .* no longer has") as err:
            build_net({**to_dict(conf), key: value}, "old.pt: net config")
        assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="unknown key"):  # a key that never existed stays an error
        build_net({**to_dict(conf), "input_transfrom": "none"})
