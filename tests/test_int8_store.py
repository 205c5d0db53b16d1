"""The int8 net's store (`advo.pipeline.cache.int8_store`) and the one conversion every calibration reuses
(`advo.depth.quantize.convert_template` + `set_ranges`): the same values as converting the calibrated net, entries
reused whole, and a damaged or foreign entry rebuilt with one log line."""
import json
import logging

import numpy as np
import pytest
import torch

from advo.depth import quantize as Q
from advo.depth.networks import DepthNet, DepthNetConfig
from advo.pipeline.cache import int8_store
from advo.pipeline.cache.int8_store import MAGIC, Int8Store, default_root

SIZE = (32, 64)  # (H, W)


@pytest.fixture(scope="module")
def tiny():
    """A small untrained net (eval), calibration frames and frames to compare on."""
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(encoder="lite")).eval()
    return net, torch.rand(4, 3, *SIZE), torch.rand(2, 3, *SIZE)


def _run(net, x):
    return net(x).numpy()


def test_fake_quant_bounds_are_hand_worked():
    low, high = Q.fake_quant_bounds(-1.0, 1.55)  # scale 0.01, zero point 100: levels -100..155 of 0.01
    assert low.dtype == np.float32 and low == np.float32(-1.0) and high == np.float32(155) * np.float32(0.01)
    assert Q.fake_quant_bounds(0.5, 2.55) == (np.float32(0.0), np.float32(255) * np.float32(0.01))  # widened to hold 0


@pytest.fixture(scope="module")
def stored(tiny, tmp_path_factory):
    """A store filled by one quantization of the tiny net (its ranges and its graph), and that net's output."""
    pytest.importorskip("openvino")
    net, calib, x = tiny
    root = tmp_path_factory.mktemp("int8")
    return root, _run(Q.quantize_depth_net(net, calib, 1, Int8Store(root)), x)


def _copy(root, to):
    for f in root.iterdir():
        (to / f.name).write_bytes(f.read_bytes())
    return Int8Store(to)


def _never(*a, **k):
    raise AssertionError("rebuilt what the store holds")


def test_a_patched_template_gives_the_calibrated_conversions_values(tiny):
    pytest.importorskip("openvino")
    net, calib, x = tiny
    ranges = Q.conv_input_ranges(net, calib)
    direct = Q.CompiledNet(Q.convert(Q.fake_quantized(net, ranges), SIZE), SIZE, 1)
    template = Q.convert_template(net, SIZE)
    placeholder = Q.CompiledNet(template, SIZE, 1)  # compiled before patching: its own copy
    Q.set_ranges(template, {k: (0.0, 1.0) for k in ranges})  # another calibration first: patching twice works
    Q.set_ranges(template, ranges)
    np.testing.assert_array_equal(_run(Q.CompiledNet(template, SIZE, 1), x), _run(direct, x))
    assert not np.array_equal(_run(placeholder, x), _run(direct, x))  # the ranges matter
    with pytest.raises(ValueError, match="FakeQuantize nodes and the ranges differ"):
        Q.set_ranges(template, {k: v for k, v in list(ranges.items())[1:]})


def test_a_net_without_a_thread_count_follows_torchs_and_keeps_its_own_copy(tiny):
    pytest.importorskip("openvino")
    net, calib, x = tiny
    ranges = Q.conv_input_ranges(net, calib)
    template = Q.convert_template(net, SIZE)
    Q.set_ranges(template, ranges)
    fixed = _run(Q.CompiledNet(template, SIZE, 1), x)
    found = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        follows = Q.CompiledNet(template, SIZE)
        Q.set_ranges(template, {k: (0.0, 1.0) for k in ranges})  # the caller's template patched after: not its copy
        one = _run(follows, x)
        torch.set_num_threads(2)
        two = _run(follows, x)  # compiled again, for two threads, from its own copy
    finally:
        torch.set_num_threads(found)
    assert sorted(follows._compiled) == [1, 2]
    np.testing.assert_array_equal(one, fixed)
    np.testing.assert_array_equal(two, fixed)  # threads split the work, not the sums


def test_the_store_keeps_ranges_and_graph_and_reuses_them_whole(tiny, stored, tmp_path, monkeypatch):
    import openvino as ov

    net, calib, x = tiny
    root, first = stored
    store = _copy(root, tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    weights = Q.weights_sha256(net)[:12]
    assert names == [f"net-{weights}-{SIZE[1]}x{SIZE[0]}-q{Q.QUANTIZER_VERSION}-ov{ov.__version__.split('-')[0]}",
                     f"ranges-{weights}-cal{Q.tensor_sha256(calib)[:12]}-q{Q.QUANTIZER_VERSION}"]
    monkeypatch.setattr(Q, "convert_template", _never)
    with monkeypatch.context() as m:
        m.setattr(Q, "conv_input_ranges", _never)
        np.testing.assert_array_equal(_run(Q.quantize_depth_net(net, calib, 1, store), x), first)
    other = _run(Q.quantize_depth_net(net, calib[:2], 1, store), x)  # other frames: new ranges, the same graph
    assert len(list(tmp_path.iterdir())) == 3 and not np.array_equal(other, first)
    torch.manual_seed(1)
    assert Q.weights_sha256(DepthNet(DepthNetConfig(encoder="lite")).eval())[:12] != weights  # other weights, other names


@pytest.mark.parametrize("entry, damage", [("net", "truncated"), ("net", "not_a_graph"), ("ranges", "foreign"),
                                           ("ranges", "flipped_byte"), ("ranges", "not_json")])
def test_a_damaged_or_foreign_entry_is_rebuilt_with_one_log_line(tiny, stored, tmp_path, caplog, monkeypatch, entry, damage):
    import hashlib

    net, calib, x = tiny
    root, first = stored
    store = _copy(root, tmp_path)
    path = next(tmp_path.glob(f"{entry}-*"))
    data = path.read_bytes()
    cut = data.index(b"\n", len(MAGIC)) + 1
    header, payload = json.loads(data[len(MAGIC):cut]), data[cut:]

    def rewrite(new_payload):
        header.update(bytes=len(new_payload), sha256=hashlib.sha256(new_payload).hexdigest())
        path.write_bytes(MAGIC + json.dumps(header).encode() + b"\n" + new_payload)

    if damage == "truncated":
        path.write_bytes(data[:len(data) // 2])
    elif damage == "foreign":
        header["identity"]["calibration_sha256"] = "0" * 64
        rewrite(payload)
    elif damage in ("not_a_graph", "not_json"):
        rewrite(b"\x05" * 64)
    else:
        path.write_bytes(data[:-3] + bytes([data[-3] ^ 1]) + data[-2:])
    if entry == "ranges":
        monkeypatch.setattr(Q, "convert_template", _never)  # the graph entry is whole: only the ranges are redone
    with caplog.at_level(logging.WARNING):
        again = _run(Q.quantize_depth_net(net, calib, 1, store), x)
    np.testing.assert_array_equal(again, first)
    warned = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warned) == 1 and "\n" not in warned[0].getMessage() and path.name in warned[0].getMessage(), warned
    assert store.load(path.name, json.loads(data[len(MAGIC):cut])["identity"]) is not None  # written again, whole


def test_store_entries_parse_only_when_whole_and_of_their_identity(tmp_path, caplog):
    store = Int8Store(tmp_path / "s")
    ident = {"weights_sha256": "ab", "input_size": (64, 32)}
    assert store.load("x", ident) is None and not caplog.records  # missing: silent
    store.save("x", ident, b"payload")
    assert store.load("x", {"weights_sha256": "ab", "input_size": [64, 32]}) == b"payload"  # as stored (JSON)
    with caplog.at_level(logging.WARNING):
        assert store.load("x", {"weights_sha256": "cd", "input_size": [64, 32]}) is None
        (tmp_path / "s" / "x").write_bytes(b"PK\x03\x04 something else")
        assert store.load("x", ident) is None
    assert ["identity differs" in caplog.records[0].getMessage(), "not an advo int8 entry" in caplog.records[1].getMessage()] == [True, True]
    with pytest.raises(ValueError, match="not a plain file name"):
        store.path("../x")


def test_an_unwritable_store_costs_the_reuse_not_the_run(tmp_path, caplog):
    (tmp_path / "file").write_text("")
    store = Int8Store(tmp_path / "file" / "int8")  # a file where the folder would go
    with caplog.at_level(logging.WARNING):
        store.save("a", {}, b"1")
        store.save("b", {}, b"2")
    assert store.load("a", {}) is None
    assert len([r for r in caplog.records if "not writable" in r.getMessage()]) == 1  # said once


def test_the_default_root_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(int8_store.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_root() == tmp_path / "xdg" / "advo" / "int8"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_root() == tmp_path / "home" / ".cache" / "advo" / "int8"
    monkeypatch.setenv(int8_store.ENV, str(tmp_path / "mine"))
    assert default_root() == tmp_path / "mine" / "int8" and Int8Store.default().root == tmp_path / "mine" / "int8"
    monkeypatch.setenv(int8_store.ENV, "")
    assert default_root() is None and Int8Store.default() is None
