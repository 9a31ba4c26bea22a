"""Reference networks, written from their papers' layer descriptions, with 4 input channels
(depth, R, G, B) and CFFGN's four outputs, so that all are trained and measured under one protocol.

GGCNN: Morrison, Corke, Leitner, "Closing the Loop for Robotic Grasping", RSS 2018: convolutions
9 x 9 / 5 x 5 / 3 x 3 with strides 3 / 2 / 2 and 32 / 16 / 8 filters, mirrored by transposed
convolutions, ReLU, no normalisation.
GRConvNet: Kumra, Joshi, Sahin, "Antipodal Robotic Grasping using Generative Residual
Convolutional Neural Network", IROS 2020: 9 x 9 conv, two 4 x 4 stride-2 convs, five residual
blocks, three transposed convs back to full resolution, BN + ReLU, dropout, with 32 base channels.
"""
from __future__ import annotations

import torch
from torch import nn

from grasp.constants import CHANNELS
from training.layers import GraspHeads, validate_input


def _center_crop(x: torch.Tensor, height, width) -> torch.Tensor:
    top = (x.shape[-2] - height) // 2
    left = (x.shape[-1] - width) // 2
    return x[..., top:top + height, left:left + width]


class GGCNN(nn.Module):
    """Generative Grasping CNN. Its total stride, 12, does not divide multiples of 32: the paddings
    make the last transposed convolution's output at least H x W, and the maps are centre-cropped."""

    def __init__(self, in_channels: int = len(CHANNELS), filters: tuple[int, int, int] = (32, 16, 8)):
        super().__init__()
        f1, f2, f3 = filters
        relu = nn.ReLU(inplace=True)
        self.encoder = nn.Sequential(
            nn.Conv2d(in_channels, f1, 9, stride=3, padding=3), relu,
            nn.Conv2d(f1, f2, 5, stride=2, padding=2), relu,
            nn.Conv2d(f2, f3, 3, stride=2, padding=1), relu,
        )
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(f3, f3, 3, stride=2, padding=1, output_padding=1), relu,
            nn.ConvTranspose2d(f3, f2, 5, stride=2, padding=2, output_padding=1), relu,
            nn.ConvTranspose2d(f2, f1, 9, stride=3, padding=3), relu,
        )
        self.heads = GraspHeads(f1, kernel_size=1)

    def forward(self, x: torch.Tensor):
        validate_input(x)
        height, width = x.shape[-2], x.shape[-1]
        features = _center_crop(self.decoder(self.encoder(x)), height, width)
        return self.heads(features)


class ResidualBlock(nn.Module):
    """Two 3 x 3 conv + BN, ReLU between, identity shortcut, ReLU after the sum."""

    def __init__(self, channels: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(x + self.body(x))


def _conv_bn_relu(conv: nn.Module, channels: int) -> nn.Sequential:
    return nn.Sequential(conv, nn.BatchNorm2d(channels), nn.ReLU(inplace=True))


class GRConvNet(nn.Module):
    """Generative Residual Convolutional Neural Network (GR-ConvNet) with `channels` base channels."""

    def __init__(self, in_channels: int = len(CHANNELS), channels: int = 32, residual_blocks: int = 5,
                 dropout: float = 0.1):
        super().__init__()
        c = channels
        self.encoder = nn.Sequential(
            _conv_bn_relu(nn.Conv2d(in_channels, c, 9, padding=4, bias=False), c),
            _conv_bn_relu(nn.Conv2d(c, 2 * c, 4, stride=2, padding=1, bias=False), 2 * c),
            _conv_bn_relu(nn.Conv2d(2 * c, 4 * c, 4, stride=2, padding=1, bias=False), 4 * c),
        )
        self.residual = nn.Sequential(*(ResidualBlock(4 * c) for _ in range(residual_blocks)))
        self.decoder = nn.Sequential(
            _conv_bn_relu(nn.ConvTranspose2d(4 * c, 2 * c, 4, stride=2, padding=1, bias=False), 2 * c),
            _conv_bn_relu(nn.ConvTranspose2d(2 * c, c, 4, stride=2, padding=1, bias=False), c),
            nn.ConvTranspose2d(c, c, 9, padding=4),
        )
        self.dropout = nn.Dropout(dropout)
        self.heads = GraspHeads(c, kernel_size=1)

    def forward(self, x: torch.Tensor):
        validate_input(x)
        return self.heads(self.dropout(self.decoder(self.residual(self.encoder(x)))))
