"""The networks: outputs, sizes, variants, MAC counting, the summary CLI and ONNX export."""
import json
import warnings

import numpy as np
import pytest
import torch
from torch import nn

from training.layers import CBAM, DSCM, MCDM, BiFPN, ConvBNAct
from training.model import (
    ARCHITECTURES,
    GraspNet,
    ModelConfig,
    _main,
    build_model,
    count_macs,
    count_parameters,
    layer_macs,
)

ABLATIONS = [a for a in ARCHITECTURES if a.startswith("baseline")]


def _check_outputs(outputs, n, h, w):
    assert isinstance(outputs, tuple) and len(outputs) == 4
    q, cos2, sin2, width = outputs
    for t in outputs:
        assert t.shape == (n, 1, h, w) and t.dtype == torch.float32
        assert torch.isfinite(t).all()
    assert 0 <= q.min() and q.max() <= 1 and 0 <= width.min() and width.max() <= 1
    assert -1 <= cos2.min() and cos2.max() <= 1 and -1 <= sin2.min() and sin2.max() <= 1


@pytest.mark.parametrize("arch", list(ARCHITECTURES))
def test_every_architecture_maps_224_and_480x640(arch):
    torch.manual_seed(0)
    model = build_model(arch).eval()
    with torch.no_grad():
        _check_outputs(model(torch.randn(2, 4, 224, 224)), 2, 224, 224)
        _check_outputs(model(torch.randn(1, 4, 480, 640)), 1, 480, 640)


@pytest.mark.parametrize("arch", list(ARCHITECTURES))
@pytest.mark.parametrize("shape, message", [((1, 4, 224, 200), "multiples of 32"),
                                            ((1, 3, 224, 224), "4 input channels")])
def test_every_architecture_rejects_bad_input(arch, shape, message):
    with pytest.raises(ValueError, match=message):
        build_model(arch)(torch.zeros(shape))


def test_cffgn_runs_at_320_and_other_multiples_of_32():
    model = build_model("cffgn").eval()
    with torch.no_grad():
        for h, w in [(320, 320), (32, 64), (96, 160)]:
            _check_outputs(model(torch.rand(1, 4, h, w)), 1, h, w)


def test_ggcnn_crop_covers_every_multiple_of_32():
    """GG-CNN's stride 12 does not divide 32k: its decoder must still give at least H x W."""
    model = build_model("ggcnn").eval()
    with torch.no_grad():
        for size in range(32, 1056, 32):
            x = torch.zeros(1, 4, size, 32)
            assert model.decoder(model.encoder(x)).shape[-2] >= size, size


def test_cffgn_parameter_count_is_0104_m():
    params = count_parameters(build_model("cffgn"))
    assert 101_900 <= params <= 106_100, params


def test_cffgn_is_lean_at_224():
    assert count_macs(build_model("cffgn"), 224, 224) < 0.2e9


def test_reference_sizes_match_their_papers():
    # GR-ConvNet reports 1.9 M parameters with 32 base channels; GG-CNN is about 62 k with one
    # depth channel, ours takes four (three more 9 x 9 x 32 input kernels: 7776 weights).
    assert 1.85e6 < count_parameters(build_model("grconvnet")) < 1.95e6
    assert 60_000 < count_parameters(build_model("ggcnn")) - 3 * 81 * 32 < 64_000


def test_ablation_variants_come_from_flags():
    def kinds(model):
        return {type(m) for m in model.modules()}

    for arch in ABLATIONS:
        model = build_model(arch)
        assert isinstance(model, GraspNet)
        mods = arch.split("+")[1:]
        assert model.config.use_dscm == ("dscm" in mods)
        assert (CBAM in kinds(model)) == ("cbam" in mods)
        assert (MCDM in kinds(model)) == ("mcdm" in mods)
        assert (BiFPN in kinds(model)) == ("bifpn" in mods)
        assert (DSCM in kinds(model)) == ("dscm" in mods)
        assert (ConvBNAct in kinds(model)) == ("dscm" not in mods)
    full = ModelConfig(use_dscm=True, use_cbam=True, use_mcdm=True, use_bifpn=True)
    assert build_model("cffgn").config == full
    sizes = {arch: count_parameters(build_model(arch)) for arch in ABLATIONS}
    assert len(set(sizes.values())) == len(sizes)  # every module changes the network
    assert sizes["baseline+dscm"] < sizes["baseline"] < sizes["baseline+cbam"] < sizes["baseline+mcdm"]


def test_build_model_errors_name_the_choices():
    with pytest.raises(ValueError, match="known: cffgn, baseline"):
        build_model("resnet")
    with pytest.raises(ValueError, match="unknown model option"):
        build_model("cffgn", use_transformer=True)
    with pytest.raises(ValueError, match="bad options for 'ggcnn'"):
        build_model("ggcnn", use_cbam=True)
    with pytest.raises(ValueError, match="two pyramid_channels"):
        build_model("cffgn", pyramid_channels=(64,))


def test_the_dscm_activation_comes_from_the_config_and_keeps_the_weights():
    mish, silu = build_model("cffgn").eval(), build_model("cffgn", activation="silu").eval()
    assert count_parameters(silu) == count_parameters(mish)
    silu.load_state_dict(mish.state_dict())   # no weights of its own: a checkpoint carries over
    assert not any(isinstance(m, torch.nn.SiLU) for m in mish.modules())
    assert sum(isinstance(m, torch.nn.SiLU) for m in silu.modules()) == 10   # every DSCM's
    x = torch.rand(1, 4, 224, 224)
    with torch.no_grad():
        assert not torch.allclose(mish(x)[0], silu(x)[0])   # q
    with pytest.raises(ValueError, match="activation must be one of"):
        build_model("cffgn", activation="gelu")


def test_overrides_from_json_lists_rebuild_the_same_config():
    a = build_model("cffgn", decoder_channels=[32, 16], stem_channels=[16, 48])
    b = build_model("cffgn", decoder_channels=(32, 16), stem_channels=(16, 48))
    assert a.config == b.config
    assert a.config.decoder_channels == (32, 16)
    assert count_parameters(a) < count_parameters(build_model("cffgn"))


def test_every_cffgn_parameter_gets_a_gradient():
    torch.manual_seed(0)
    model = build_model("cffgn").train()
    outputs = model(torch.randn(2, 4, 64, 64))
    sum(o.mean() for o in outputs).backward()
    no_grad = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert no_grad == []


def test_cffgn_trains_with_deterministic_algorithms():
    torch.manual_seed(0)
    previous = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        grads = []
        for _ in range(2):
            torch.manual_seed(1)
            model = build_model("cffgn").train()
            x = torch.randn(2, 4, 64, 64)
            sum(o.square().mean() for o in model(x)).backward()
            grads.append(torch.cat([p.grad.flatten() for p in model.parameters()]))
        assert torch.equal(grads[0], grads[1])
    finally:
        torch.use_deterministic_algorithms(previous)


def test_dropout_only_in_training():
    model = build_model("cffgn")
    assert any(isinstance(m, nn.Dropout) and m.p == 0.3 for m in model.modules())
    x = torch.randn(1, 4, 64, 64)
    model.eval()
    with torch.no_grad():
        assert torch.equal(model(x)[0], model(x)[0])


def test_mac_counting_by_hand():
    model = nn.Sequential(nn.Conv2d(4, 8, 3, padding=1), nn.Conv2d(8, 8, 3, padding=1, groups=8),
                          nn.ConvTranspose2d(8, 2, 4, stride=2, padding=1))
    macs = layer_macs(model, 32, 64)
    assert macs == {"0": 32 * 64 * 8 * 4 * 9, "1": 32 * 64 * 8 * 1 * 9, "2": 32 * 64 * 8 * 2 * 16}
    assert count_macs(nn.Sequential(nn.Flatten(), nn.Linear(4 * 32 * 32, 10)), 32, 32) == 4 * 32 * 32 * 10


def test_cli_json_and_summary(capsys):
    assert _main(["--arch", "cffgn", "--json", "--size", "224"]) == 0
    out = json.loads(capsys.readouterr().out)
    model = build_model("cffgn")
    assert out == {"arch": "cffgn", "params": count_parameters(model), "macs": count_macs(model, 224, 224)}

    assert _main(["--arch", "ggcnn", "--summary", "--height", "480", "--width", "640"]) == 0
    text = capsys.readouterr().out
    assert "ggcnn at 480 x 640" in text and "encoder" in text and "heads" in text
    total = [line for line in text.splitlines() if line.startswith("total")][0]
    assert f"{count_parameters(build_model('ggcnn')):,}" in total


@pytest.mark.parametrize("argv, message", [(["--arch", "nope"], "unknown architecture"),
                                          (["--size", "100"], "multiples of 32")])
def test_cli_rejects_bad_arguments(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("arch", ["cffgn", "ggcnn"])
def test_onnx_export_with_dynamic_size_runs_in_onnxruntime(arch, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = build_model(arch).eval()
    path = tmp_path / f"{arch}.onnx"
    names = ["q", "cos2", "sin2", "width"]
    axes = {0: "n", 2: "h", 3: "w"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (torch.zeros(1, 4, 224, 224),), str(path), dynamo=False, opset_version=18,
                          input_names=["x"], output_names=names,
                          dynamic_axes={"x": axes, **{n: axes for n in names}})
    if arch == "cffgn":  # Mish in its vectorisable form: onnxruntime's Softplus on feature maps is slow
        onnx = pytest.importorskip("onnx")
        graph = onnx.load(str(path)).graph
        softplus_inputs = [node.input[0] for node in graph.node if node.op_type == "Softplus"]
        assert all(name.endswith("_fusion.0.logits") or name.endswith("_fusion.1.logits")
                   for name in softplus_inputs), softplus_inputs  # only the BiFPN fusion weights
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for n, h, w in [(1, 224, 224), (2, 480, 640)]:
        x = torch.randn(n, 4, h, w)
        with torch.no_grad():
            expected = model(x)
        got = session.run(None, {"x": x.numpy()})
        for e, g in zip(expected, got):
            assert g.shape == (n, 1, h, w)
            np.testing.assert_allclose(g, e.numpy(), rtol=1e-4, atol=1e-5)


def test_the_heads_padding_changes_only_the_border_and_keeps_the_weights():
    zeros, replicate = build_model("cffgn").eval(), build_model("cffgn", head_padding="replicate").eval()
    replicate.load_state_dict(zeros.state_dict())
    x = torch.rand(1, 4, 224, 224)
    with torch.no_grad():
        a, b = zeros(x)[0], replicate(x)[0]
    # The heads run at 1/2 resolution and are resized x2: their border row reaches 3 output pixels in.
    assert torch.equal(a[..., 3:-3, 3:-3], b[..., 3:-3, 3:-3]) and not torch.equal(a[..., 2, 3:-3], b[..., 2, 3:-3])
    with pytest.raises(ValueError, match="head_padding must be one of"):
        build_model("cffgn", head_padding="reflect")

