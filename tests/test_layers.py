"""The paper's building blocks, checked against hand-computed values."""
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from training.layers import (
    BiFPN,
    CBAM,
    DSCM,
    MCDM,
    ChannelAttention,
    ConvBNAct,
    FastNormalizedFusion,
    GraspHeads,
    Mish,
    SpatialAttention,
    validate_input,
)


def _identity_bn(bn: nn.BatchNorm2d) -> None:
    bn.reset_parameters()
    bn.reset_running_stats()  # mean 0, var 1, weight 1, bias 0: y = x / sqrt(1 + eps)


def test_dscm_is_depthwise_then_pointwise_then_bn_mish():
    torch.manual_seed(0)
    block = DSCM(6, 10, kernel_size=5, stride=2).eval()
    dw, pw, bn = block[0], block[1], block[2]
    assert dw.groups == 6 and dw.kernel_size == (5, 5) and dw.stride == (2, 2)
    assert pw.kernel_size == (1, 1) and pw.in_channels == 6 and pw.out_channels == 10
    # Parameters of the factorisation: C k^2 + C C' (+ BN), not C C' k^2.
    assert sum(p.numel() for p in block.parameters()) == 6 * 25 + 6 * 10 + 2 * 10
    bn.running_mean.uniform_(-1, 1)
    bn.running_var.uniform_(0.5, 2)
    x = torch.randn(2, 6, 32, 32)
    expected = F.conv2d(x, dw.weight, stride=2, padding=2, groups=6)            # eq. 8
    expected = F.conv2d(expected, pw.weight)                                    # eq. 9
    expected = (expected - bn.running_mean[:, None, None]) / torch.sqrt(bn.running_var[:, None, None] + bn.eps)
    expected = expected * bn.weight[:, None, None] + bn.bias[:, None, None]
    expected = expected * torch.tanh(F.softplus(expected))                      # Mish
    out = block(x)
    assert out.shape == (2, 10, 16, 16)
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)


def test_conv_bn_act_keeps_size_at_stride_one_and_halves_at_two():
    x = torch.randn(1, 3, 32, 32)
    assert ConvBNAct(3, 5, 9)(x).shape == (1, 5, 32, 32)
    assert ConvBNAct(3, 5, 5, stride=2)(x).shape == (1, 5, 16, 16)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch.jit.trace: the tracing path is the point
def test_mish_export_form_matches_eager_and_stays_finite():
    x = torch.cat([torch.linspace(-100, 100, 20001), torch.tensor([-1e4, 1e4, 0.0])])
    traced = torch.jit.trace(Mish(), x)  # the tracing branch: the exp-based formula
    assert "exp" in traced.graph.str().lower()
    out = traced(x)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, F.mish(x), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(Mish()(x), F.mish(x))


def test_cbam_with_zero_weights_scales_by_one_quarter():
    """All-zero MLP and 7x7 conv: both attention maps are sigmoid(0) = 0.5, output = x / 4."""
    cbam = CBAM(8, reduction=4)
    for p in cbam.parameters():
        nn.init.zeros_(p)
    x = torch.randn(2, 8, 16, 16)
    torch.testing.assert_close(cbam(x), x * 0.25)


def test_channel_attention_on_constant_input_is_twice_the_mlp():
    """Constant maps: average = max = the constant, so M_c = sigmoid(2 * MLP(v))."""
    torch.manual_seed(1)
    att = ChannelAttention(8, reduction=2)
    v = torch.randn(8)
    x = v[None, :, None, None].expand(1, 8, 12, 12).contiguous()
    w0, b0 = att.mlp[0].weight[:, :, 0, 0], att.mlp[0].bias
    w1, b1 = att.mlp[2].weight[:, :, 0, 0], att.mlp[2].bias
    assert w0.shape == (4, 8) and w1.shape == (8, 4)  # reduction r = 2
    mlp = w1 @ torch.relu(w0 @ v + b0) + b1
    torch.testing.assert_close(att(x).flatten(), torch.sigmoid(2 * mlp))


def test_channel_attention_uses_both_average_and_max():
    att = ChannelAttention(2, reduction=1)
    with torch.no_grad():  # MLP = identity on the descriptors
        att.mlp[0].weight.copy_(torch.eye(2)[:, :, None, None])
        att.mlp[0].bias.zero_()
        att.mlp[2].weight.copy_(torch.eye(2)[:, :, None, None])
        att.mlp[2].bias.zero_()
    x = torch.zeros(1, 2, 4, 4)
    x[0, 0, 1, 2] = 16.0  # channel 0: mean 1, max 16; channel 1: all zero
    torch.testing.assert_close(att(x).flatten(), torch.sigmoid(torch.tensor([1.0 + 16.0, 0.0])))


def test_spatial_attention_on_constant_input():
    """Constant channels c: mean and max maps are constant; away from the zero padding the 7x7 conv
    gives sum(w_mean) * mean(c) + sum(w_max) * max(c) + b."""
    torch.manual_seed(2)
    att = SpatialAttention(7)
    c = torch.tensor([0.5, -1.0, 2.0])
    x = c[None, :, None, None].expand(1, 3, 16, 16).contiguous()
    w, b = att.conv.weight[0], att.conv.bias[0]
    interior = torch.sigmoid(w[0].sum() * c.mean() + w[1].sum() * c.max() + b)
    out = att(x)[0, 0]
    assert out.shape == (16, 16)
    torch.testing.assert_close(out[3:-3, 3:-3], interior.expand(10, 10))
    assert not torch.allclose(out[0, 0], interior)  # the border sees the padding


def test_cbam_applies_channel_then_spatial_attention():
    torch.manual_seed(3)
    cbam = CBAM(8, reduction=2)
    x = torch.randn(2, 8, 10, 10)
    refined = x * cbam.channel(x)
    torch.testing.assert_close(cbam(x), refined * cbam.spatial(refined))


def test_mcdm_branch_receptive_fields_are_1_3_5_9():
    """All weights 1, an impulse in the middle: each branch's non-zero outputs are its kernel's taps."""
    mcdm = MCDM(1, 4).eval()
    with torch.no_grad():
        for branch in mcdm.branches:
            branch[0].weight.fill_(1.0)
            branch[0].bias.zero_()
    _identity_bn(mcdm.bn)
    x = torch.zeros(1, 1, 21, 21)
    x[0, 0, 10, 10] = 1.0
    out = mcdm(x)[0]
    assert out.shape == (4, 21, 21)
    for channel, (extent, step) in enumerate([(1, 1), (3, 1), (5, 2), (9, 4)]):
        rows, cols = torch.nonzero(out[channel], as_tuple=True)
        taps = sorted({(int(r) - 10, int(c) - 10) for r, c in zip(rows, cols)})
        offsets = range(-(extent // 2), extent // 2 + 1, step)
        assert taps == sorted((r, c) for r in offsets for c in offsets), channel
        assert max(r for r, _ in taps) - min(r for r, _ in taps) + 1 == extent


def test_mcdm_concatenates_then_bn_relu():
    torch.manual_seed(4)
    mcdm = MCDM(6, 8).eval()
    x = torch.randn(1, 6, 16, 16)
    cat = torch.cat([b(x) for b in mcdm.branches], dim=1)
    torch.testing.assert_close(mcdm(x), F.relu(mcdm.bn(cat)))
    with pytest.raises(ValueError, match="multiple of 4"):
        MCDM(6, 10)


def test_fast_normalised_fusion_weights_non_negative_and_sum_to_one():
    fusion = FastNormalizedFusion(3)
    torch.testing.assert_close(fusion.weights(), torch.full((3,), 1 / (3 + 1e-4)))
    # Drive the first weight down hard: it approaches 0 but never goes negative; the sum stays 1.
    opt = torch.optim.SGD(fusion.parameters(), lr=50.0)
    for _ in range(50):
        opt.zero_grad()
        fusion.weights()[0].backward()
        opt.step()
        w = fusion.weights().detach()
        assert (w >= 0).all()
        assert abs(float(w.sum()) - 1.0) < 1e-3
    assert float(fusion.weights()[0].detach()) < 0.01
    with torch.no_grad():
        fusion.logits.copy_(torch.tensor([-30.0, 5.0, -2.0]))
    w = fusion.weights().detach()
    assert (w >= 0).all() and abs(float(w.sum()) - 1.0) < 1e-3
    a, b, c = torch.randn(3, 1, 2, 4, 4)
    torch.testing.assert_close(fusion([a, b, c]), w[0] * a + w[1] * b + w[2] * c)


def test_bifpn_shapes_weights_and_gradients():
    torch.manual_seed(5)
    bifpn = BiFPN(8, levels=3, make_conv=DSCM)
    feats = [torch.randn(2, 8, 16 // 2 ** i, 16 // 2 ** i) for i in range(3)]
    outs = bifpn(feats)
    assert [o.shape for o in outs] == [f.shape for f in feats]
    # Two-input nodes top-down, three-input nodes bottom-up except at the coarsest level.
    assert [f.logits.numel() for f in bifpn.td_fusion] == [2, 2]
    assert [f.logits.numel() for f in bifpn.bu_fusion] == [3, 2]
    sum(o.square().mean() for o in outs).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in bifpn.parameters())
    with pytest.raises(ValueError, match="at least 3"):
        BiFPN(8, levels=2, make_conv=DSCM)
    with pytest.raises(ValueError, match="3 levels"):
        bifpn(feats[:2])


def test_bifpn_top_down_node_follows_equation_19():
    torch.manual_seed(6)
    bifpn = BiFPN(4, levels=3, make_conv=DSCM).eval()
    feats = [torch.randn(1, 4, 8 // 2 ** i, 8 // 2 ** i) for i in range(3)]
    w = bifpn.td_fusion[1].weights()
    up = F.interpolate(feats[2], scale_factor=2.0, mode="nearest")
    p4_td = bifpn.td_conv[1](w[0] * feats[1] + w[1] * up)
    w = bifpn.td_fusion[0].weights()
    p3_out = bifpn.td_conv[0](w[0] * feats[0] + w[1] * F.interpolate(p4_td, scale_factor=2.0))
    torch.testing.assert_close(bifpn(feats)[0], p3_out)


def test_grasp_heads_ranges_and_upsampling():
    heads = GraspHeads(3, kernel_size=3, upsample=2)
    with torch.no_grad():
        heads.maps.weight.mul_(100)  # saturate: ranges must still hold
    q, cos2, sin2, width = heads(torch.randn(2, 3, 8, 8))
    assert all(t.shape == (2, 1, 16, 16) for t in (q, cos2, sin2, width))
    assert q.min() >= 0 and q.max() <= 1 and width.min() >= 0 and width.max() <= 1
    assert cos2.min() >= -1 and cos2.max() <= 1 and sin2.min() >= -1 and sin2.max() <= 1
    assert cos2.min() < 0 < cos2.max()  # tanh, not a sigmoid


@pytest.mark.parametrize("shape, message", [
    ((1, 3, 224, 224), "4 input channels"),
    ((1, 5, 224, 224), "4 input channels"),
    ((1, 4, 225, 224), "multiples of 32"),
    ((1, 4, 224, 100), "multiples of 32"),
    ((4, 224, 224), "4-D input"),
])
def test_validate_input_rejects_bad_shapes(shape, message):
    with pytest.raises(ValueError, match=message):
        validate_input(torch.zeros(shape))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_validate_input_accepts_good_shapes_and_is_skipped_while_tracing():
    validate_input(torch.zeros(2, 4, 480, 640))

    class Checked(nn.Module):
        def forward(self, x):
            validate_input(x)
            return x * 2

    traced = torch.jit.trace(Checked(), torch.zeros(1, 4, 32, 32))
    assert traced(torch.ones(1, 3, 10, 10)).shape == (1, 3, 10, 10)  # no check baked in
