"""Building blocks of CFFGN (Li & Zheng, Sensors 2024), one nn.Module per idea of the paper.

DSCM (section 4.3), CBAM = ChannelAttention + SpatialAttention (4.4.1), MCDM (4.4.2),
BiFPN with fast normalised fusion (4.4.3), the progressive UpsampleStage (4.8.3) and the four
GraspHeads. Also the input check that every network of the project runs first.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from grasp.constants import CHANNELS, SIZE_MULTIPLE

ConvFactory = Callable[[int, int, int, int], nn.Module]  # (in, out, kernel, stride) -> block


def _tracing() -> bool:
    """True while torch.jit tracing / ONNX export / torch.compile records the graph: shape checks
    would be baked in (or break dynamic axes) there, so they are skipped."""
    return (
        torch.jit.is_tracing()
        or torch.onnx.is_in_onnx_export()
        or torch.compiler.is_compiling()
    )


def validate_input(x: torch.Tensor, multiple: int = SIZE_MULTIPLE) -> None:
    """Raise ValueError unless x is N x 4 x H x W with H and W multiples of `multiple`."""
    if _tracing():
        return
    if x.dim() != 4:
        raise ValueError(f"expected a 4-D input N x {len(CHANNELS)} x H x W, got shape {tuple(x.shape)}")
    n, c, h, w = x.shape
    if c != len(CHANNELS):
        raise ValueError(
            f"expected {len(CHANNELS)} input channels {CHANNELS}, got {c} (shape {tuple(x.shape)})"
        )
    if h % multiple or w % multiple or h == 0 or w == 0:
        raise ValueError(f"input height and width must be positive multiples of {multiple}, got {h} x {w}")


class Mish(nn.Module):
    """Mish, x * tanh(softplus(x)) (the DSCM's activation).

    Eager mode uses PyTorch's fused kernel. In a traced/exported graph the same function is
    written as x * n / (n + 2) with n = e^x (e^x + 2), which is exactly tanh(softplus(x)) times x:
    onnxruntime's Softplus kernel is scalar and was most of CFFGN's CPU time, Exp/Mul/Div are
    vectorised. x is clamped at 20 inside the exponential only (tanh(softplus(20)) = 1 in float32)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not _tracing():
            return F.mish(x)
        e = torch.exp(torch.clamp(x, max=20.0))
        n = e * (e + 2.0)
        return x * n / (n + 2.0)


# The DSCM's activation by name (ModelConfig.activation). Mish is the paper's; SiLU (x sigmoid(x)) is
# its closest parameter-free neighbour that onnxruntime keeps in its blocked NCHWc layout (one fused
# kernel), where Mish's exponential and division leave it (docs/benchmarks.md).
ACTIVATIONS: dict[str, type[nn.Module]] = {"mish": Mish, "silu": nn.SiLU}


class ConvBNAct(nn.Sequential):
    """Standard k x k convolution, BN, ReLU: the Baseline's plain convolution (Figure 11)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1,
                 dilation: int = 1):
        padding = dilation * (kernel_size - 1) // 2
        super().__init__(
            nn.Conv2d(in_channels, out_channels, kernel_size, stride, padding, dilation=dilation, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


class DSCM(nn.Sequential):
    """Depth-wise Separable Convolution Module (eqs. 8-10): depth-wise k x k convolution (one kernel per
    channel, carrying the stride), point-wise 1 x 1 convolution across channels, BN, Mish (or
    ``activation``)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1,
                 activation: type[nn.Module] = Mish):
        super().__init__(
            nn.Conv2d(in_channels, in_channels, kernel_size, stride, (kernel_size - 1) // 2,
                      groups=in_channels, bias=False),
            nn.Conv2d(in_channels, out_channels, 1, bias=False),
            nn.BatchNorm2d(out_channels),
            activation(),
        )


class ChannelAttention(nn.Module):
    """M_c(F) = sigmoid(MLP(avgpool F) + MLP(maxpool F)), one shared two-layer MLP with reduction r
    (eq. 13), returned as N x C x 1 x 1."""

    def __init__(self, channels: int, reduction: int = 8):
        super().__init__()
        hidden = max(channels // reduction, 1)
        # 1 x 1 convolutions on the pooled N x C x 1 x 1 descriptors are the MLP's two linear layers.
        self.mlp = nn.Sequential(
            nn.Conv2d(channels, hidden, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        avg = x.mean(dim=(2, 3), keepdim=True)
        peak = x.amax(dim=(2, 3), keepdim=True)
        return torch.sigmoid(self.mlp(avg) + self.mlp(peak))


class SpatialAttention(nn.Module):
    """M_s(F) = sigmoid(conv7x7([mean_c F ; max_c F])) (eqs. 14-16), returned as N x 1 x H x W."""

    def __init__(self, kernel_size: int = 7):
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel_size, padding=(kernel_size - 1) // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return torch.sigmoid(self.conv(pooled))


class CBAM(nn.Module):
    """Convolutional Block Attention Module: channel attention, then spatial attention on the
    channel-refined features (eq. 17)."""

    def __init__(self, channels: int, reduction: int = 8, spatial_kernel: int = 7):
        super().__init__()
        self.channel = ChannelAttention(channels, reduction)
        self.spatial = SpatialAttention(spatial_kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x * self.channel(x)
        return x * self.spatial(x)


class MCDM(nn.Module):
    """Multi-scale Dilated Convolution Module (Figure 9): four parallel branches (1 x 1, and 3 x 3 at
    dilation 1, 2, 4: receptive fields 1, 3, 5, 9), each conv + ReLU, concatenated, BN, ReLU."""

    dilations = (1, 2, 4)

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        if out_channels % 4:
            raise ValueError(f"MCDM out_channels must be a multiple of 4 (four branches), got {out_channels}")
        branch = out_channels // 4
        self.branches = nn.ModuleList(
            [nn.Sequential(nn.Conv2d(in_channels, branch, 1), nn.ReLU(inplace=True))]
            + [nn.Sequential(nn.Conv2d(in_channels, branch, 3, padding=d, dilation=d), nn.ReLU(inplace=True))
               for d in self.dilations]
        )
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(torch.cat([b(x) for b in self.branches], dim=1)))


class FastNormalizedFusion(nn.Module):
    """sum_i w_i x_i with w_i = a_i / (eps + sum_j a_j) (eq. 21), eps = 1e-4.

    The non-negative a_i are softplus of free parameters (initialised so that a_i = 1): unlike the
    ReLU of EfficientDet, an input whose weight went negative cannot die and all-zero weights
    cannot happen, so the weights always sum to 1 (up to eps)."""

    def __init__(self, n_inputs: int, eps: float = 1e-4):
        super().__init__()
        self.eps = eps
        self.logits = nn.Parameter(torch.full((n_inputs,), float(torch.log(torch.expm1(torch.tensor(1.0))))))

    def weights(self) -> torch.Tensor:
        a = F.softplus(self.logits)
        return a / (self.eps + a.sum())

    def forward(self, inputs: Sequence[torch.Tensor]) -> torch.Tensor:
        w = self.weights()
        out = w[0] * inputs[0]
        for i in range(1, len(inputs)):
            out = out + w[i] * inputs[i]
        return out


class BiFPN(nn.Module):
    """One bidirectional feature pyramid layer over L >= 3 levels, finest first, each with
    `channels` channels and half the resolution of the previous (eqs. 19-20):

        P_i^td  = conv(w1 P_i^in + w2 up(P_{i+1}^td))                     (top-down, i = L-2 .. 0)
        P_i^out = conv(w1 P_i^in + w2 P_i^td + w3 down(P_{i-1}^out))      (bottom-up, i = 1 .. L-1)

    with P_{L-1}^td = P_{L-1}^in, P_0^out = P_0^td, and at the coarsest level only two inputs.
    up = nearest x2, down = 2 x 2 max pooling; conv = `make_conv(channels, channels, 3, 1)`."""

    def __init__(self, channels: int, levels: int, make_conv: ConvFactory):
        super().__init__()
        if levels < 3:
            raise ValueError(f"BiFPN needs at least 3 pyramid levels, got {levels}")
        self.levels = levels
        self.td_fusion = nn.ModuleList(FastNormalizedFusion(2) for _ in range(levels - 1))
        self.td_conv = nn.ModuleList(make_conv(channels, channels, 3, 1) for _ in range(levels - 1))
        self.bu_fusion = nn.ModuleList(
            FastNormalizedFusion(3 if i < levels - 1 else 2) for i in range(1, levels))
        self.bu_conv = nn.ModuleList(make_conv(channels, channels, 3, 1) for _ in range(levels - 1))

    def forward(self, features: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        if len(features) != self.levels:
            raise ValueError(f"BiFPN built for {self.levels} levels, got {len(features)}")
        td = list(features)
        for i in range(self.levels - 2, -1, -1):  # top-down: coarse semantics into fine levels
            k = i  # module index
            up = F.interpolate(td[i + 1], scale_factor=2.0, mode="nearest")
            td[i] = self.td_conv[k](self.td_fusion[k]([features[i], up]))
        out = [td[0]]
        for i in range(1, self.levels):  # bottom-up: fine detail back into coarse levels
            down = F.max_pool2d(out[i - 1], 2)
            inputs = [features[i], td[i], down] if i < self.levels - 1 else [features[i], down]
            out.append(self.bu_conv[i - 1](self.bu_fusion[i - 1](inputs)))
        return out


class UpsampleStage(nn.Module):
    """One step of the progressive upsampling (section 4.8.3): 3 x 3 convolution, then bilinear x2."""

    def __init__(self, in_channels: int, out_channels: int, make_conv: ConvFactory):
        super().__init__()
        self.conv = make_conv(in_channels, out_channels, 3, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.interpolate(self.conv(x), scale_factor=2.0, mode="bilinear", align_corners=False)


class GraspHeads(nn.Module):
    """The four output heads, as one convolution with four output channels (one op instead of four):
    Q and width through a sigmoid ([0, 1]), cos 2phi and sin 2phi through tanh ([-1, 1]).
    With upsample > 1 the four logit maps are first resized bilinearly by that factor (cheap: four
    channels), so that the network's last features need not be at full resolution."""

    def __init__(self, in_channels: int, kernel_size: int = 1, upsample: int = 1, padding_mode: str = "zeros"):
        super().__init__()
        self.maps = nn.Conv2d(in_channels, 4, kernel_size, padding=(kernel_size - 1) // 2, padding_mode=padding_mode)
        self.upsample = upsample

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.finish(self.maps(x))

    def finish(self, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The four logit maps -> the four output maps (resized, then squashed)."""
        if self.upsample != 1:
            logits = F.interpolate(logits, scale_factor=float(self.upsample), mode="bilinear",
                                   align_corners=False)
        q, cos2, sin2, width = torch.split(logits, 1, dim=1)
        return torch.sigmoid(q), torch.tanh(cos2), torch.tanh(sin2), torch.sigmoid(width)
