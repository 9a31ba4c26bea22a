"""export.fold: the last bilinear x2 folded into the heads' convolution gives the same maps."""
import onnx
import pytest
import torch
import torch.nn.functional as F

from export.fold import PolyphaseHeads, bilinear_x2_taps, fold_heads
from export.onnx_export import check_parity, export_onnx, model_metadata
from training.layers import GraspHeads
from training.model import build_model


@pytest.mark.parametrize("kernel_size", [1, 3, 5, 7])
def test_the_taps_are_resize_then_convolution_in_one_dimension(kernel_size):
    torch.manual_seed(kernel_size)
    x, w = torch.randn(1, 1, 9, dtype=torch.float64), torch.randn(1, 1, kernel_size, dtype=torch.float64)
    half = (kernel_size - 1) // 2
    up = F.interpolate(x, scale_factor=2.0, mode="linear", align_corners=False)
    expected = F.conv1d(F.pad(up, (half, half), mode="replicate"), w)[0, 0]
    taps, reach = bilinear_x2_taps(kernel_size)
    padded = F.pad(x, (reach, reach), mode="replicate")
    for phase in range(2):
        got = F.conv1d(padded, (taps[phase] @ w[0, 0]).view(1, 1, -1))[0, 0]
        assert torch.allclose(got, expected[phase::2], atol=1e-12)


@pytest.mark.parametrize("kernel_size", [1, 3, 5])
def test_the_folded_heads_are_the_resize_then_the_heads(kernel_size):
    torch.manual_seed(kernel_size)
    heads = GraspHeads(16, kernel_size, upsample=2, padding_mode="replicate")
    torch.nn.init.normal_(heads.maps.weight, std=0.3)
    folded = PolyphaseHeads(heads)
    for shape in [(2, 16, 28, 28), (1, 16, 7, 12)]:
        h = torch.randn(*shape)
        with torch.no_grad():
            expected = heads(F.interpolate(h, scale_factor=2.0, mode="bilinear", align_corners=False))
            got = folded(h)
        assert all(a.shape == b.shape == (shape[0], 1, shape[2] * 4, shape[3] * 4) for a, b in zip(expected, got))
        assert max(float((a - b).abs().max()) for a, b in zip(expected, got)) < 1e-5
        assert min(float(a.std()) for a in expected) > 0.1  # maps far from flat: not a trivial match


@pytest.mark.parametrize("arch", ["cffgn", "baseline"])
def test_a_folded_network_gives_the_same_maps(arch):
    model = build_model(arch, head_padding="replicate").eval()
    folded = fold_heads(model)
    assert isinstance(folded.heads, PolyphaseHeads) and folded is not model
    assert not isinstance(model.heads, PolyphaseHeads)  # the model itself is left as it was
    for shape in [(1, 4, 224, 224), (2, 4, 64, 96)]:
        x = torch.rand(*shape) - 0.5
        with torch.no_grad():
            assert max(float((a - b).abs().max()) for a, b in zip(model(x), folded(x))) < 1e-5


def test_zero_padded_heads_are_not_folded():
    model = build_model("cffgn").eval()
    assert fold_heads(model) is model
    reference = build_model("ggcnn")  # not a GraspNet: exported as it is
    assert fold_heads(reference) is reference
    with pytest.raises(ValueError, match="replicate-padded"):
        PolyphaseHeads(GraspHeads(16, 3))


def test_the_export_writes_the_folded_graph_and_matches_the_network(tmp_path):
    graphs = {}
    for padding in ("zeros", "replicate"):
        model = build_model("cffgn", head_padding=padding).eval()
        out = export_onnx(model, tmp_path / f"{padding}.onnx", model_metadata(model, "cffgn", padding, None, None))
        assert max(r.max_abs_diff for r in check_parity(model, out)) < 1e-5
        graphs[padding] = [node.op_type for node in onnx.load(str(out)).graph.node]
    assert graphs["replicate"].count("Resize") == graphs["zeros"].count("Resize") - 1
    assert graphs["replicate"].count("DepthToSpace") == 1 and "DepthToSpace" not in graphs["zeros"]
