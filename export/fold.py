"""The heads' convolution folded into the resolution below it, for the exported graph.

The last decoder stage ends with a bilinear x2 (``UpsampleStage``) and the heads' k x k
convolution runs on its output. Both are linear, so on each of the four output phases (even/odd
row, even/odd column) the pair is one convolution of the unresized features: a single
convolution with 4 x 4 output channels at half the resolution, then ``pixel_shuffle`` (ONNX
DepthToSpace). That skips resizing 16 feature channels and gives onnxruntime's blocked (NCHWc)
convolution 16 output channels instead of 4 padded to its block of 8.

It is exact only where the convolution pads by replicating the border (``head_padding =
"replicate"``): bilinear resizing clamps at the border, so the replicate-padded low-resolution
features resize to exactly the replicate-padded upsampled ones; with zero padding the outermost
row and column would differ. Models with zero-padded heads are exported unfolded.
"""
from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from training.layers import GraspHeads, UpsampleStage
from training.model import GraspNet

PHASES = 2  # the bilinear x2 of UpsampleStage


def bilinear_x2_taps(kernel_size: int) -> tuple[torch.Tensor, int]:
    """For each output phase p of (bilinear x2, then a 1-D convolution of ``kernel_size`` taps): the
    matrix A_p[d, t] that maps tap t of the convolution to the input offset d (from -reach to reach)
    it reads through the resize, and that reach. Bilinear x2 with align_corners=False makes
    up[2i] = x[i-1] / 4 + 3 x[i] / 4 and up[2i + 1] = 3 x[i] / 4 + x[i + 1] / 4."""
    half = (kernel_size - 1) // 2
    reach = half // 2 + 1  # the farthest input offset any phase reads
    taps = torch.zeros(PHASES, 2 * reach + 1, kernel_size, dtype=torch.float64)
    for phase in range(PHASES):
        for t in range(kernel_size):
            e, odd = divmod(phase + t - half, 2)  # up[2i + phase + t - half] = up[2(i + e) + odd]
            lo, hi = (e - 1, e) if not odd else (e, e + 1)
            taps[phase, lo + reach, t] += 0.25 if not odd else 0.75
            taps[phase, hi + reach, t] += 0.75 if not odd else 0.25
    return taps, reach


class PolyphaseHeads(nn.Module):
    """(bilinear x2 -> ``heads``) on the features before the resize: replicate padding, one
    convolution to the four phases of each map, pixel_shuffle, then the heads' own resize and
    activations (``GraspHeads.finish``)."""

    def __init__(self, heads: GraspHeads):
        super().__init__()
        conv = heads.maps
        if conv.padding_mode != "replicate" or conv.stride != (1, 1) or conv.dilation != (1, 1) \
                or conv.kernel_size[0] != conv.kernel_size[1] or conv.kernel_size[0] % 2 == 0:
            raise ValueError("only an odd square, stride-1, replicate-padded heads' convolution folds exactly")
        taps, self.reach = bilinear_x2_taps(conv.kernel_size[0])
        weight = conv.weight.detach().double()  # out x in x k x k
        # Output channel c * 4 + py * 2 + px is phase (py, px) of map c: pixel_shuffle's order.
        phases = torch.einsum("yau,xbv,ciuv->cyxiab", taps, taps, weight)
        out, inp = weight.shape[:2]
        self.register_buffer("weight", phases.reshape(out * PHASES * PHASES, inp, *phases.shape[-2:]).float())
        self.register_buffer("bias", conv.bias.detach().repeat_interleave(PHASES * PHASES).clone())
        self.heads = heads

    def forward(self, x: torch.Tensor):
        r = self.reach
        phases = F.conv2d(F.pad(x, (r, r, r, r), mode="replicate"), self.weight, self.bias)
        return self.heads.finish(F.pixel_shuffle(phases, PHASES))


def fold_heads(model: nn.Module) -> nn.Module:
    """A copy of ``model`` with its last upsampling folded into the heads where that is exact
    (a GraspNet with replicate-padded heads); otherwise ``model`` itself."""
    if not isinstance(model, GraspNet) or model.config.head_padding != "replicate":
        return model
    last = model.decoder[-1]
    if not isinstance(last, UpsampleStage):
        return model
    folded = copy.deepcopy(model)
    folded.decoder[-1] = last.conv  # the stage without its resize, which the heads now do
    folded.heads = PolyphaseHeads(folded.heads)
    return folded
