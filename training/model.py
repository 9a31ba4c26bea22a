"""CFFGN and its ablation variants, built from one ModelConfig; the registry of all architectures.

    model = build_model("cffgn")                       # or any name in ARCHITECTURES
    q, cos2, sin2, width = model(x)                    # x: N x 4 x H x W, H and W multiples of 32

`python -m training.model --arch cffgn --summary [--size 224 | --height H --width W] [--json]`
prints a per-module table of parameters and multiply-accumulates (MACs).
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from grasp.timing import median_ms
from grasp.constants import CHANNELS, CROP_SIZE
from training.layers import (
    ACTIVATIONS,
    BiFPN,
    CBAM,
    DSCM,
    MCDM,
    ConvBNAct,
    GraspHeads,
    UpsampleStage,
    validate_input,
)
from training.references import GGCNN, GRConvNet

STEM_STRIDE = 8  # 9 x 9 conv stride 2, 5 x 5 conv stride 2, 2 x 2 max pooling
HEAD_PADDINGS = ("zeros", "replicate")
# ModelConfig options that no weight depends on: a checkpoint's weights load under any of their values.
PARAMETER_FREE_OPTIONS = ("activation", "head_padding")


@dataclass(frozen=True)
class ModelConfig:
    """Everything that defines a GraspNet. The four use_* flags select the paper's modules;
    with all four on (and these widths) it is CFFGN, with all off the Baseline of Figure 11."""

    use_dscm: bool = True
    use_cbam: bool = True
    use_mcdm: bool = True
    use_bifpn: bool = True
    in_channels: int = len(CHANNELS)
    # Stem (Figure 11): k0 x k0 conv stride 2, k1 x k1 conv stride 2, 2 x 2 max pool -> 1/8 resolution.
    stem_channels: tuple[int, int] = (16, 64)
    stem_kernels: tuple[int, int] = (9, 5)
    # Extra stride-2 stages below 1/8 that give BiFPN its pyramid (only built with use_bifpn).
    pyramid_channels: tuple[int, ...] = (96, 208)
    bifpn_channels: int = 64
    # Progressive upsampling stages (3 x 3 conv, bilinear x2) from 1/8; the heads' maps are
    # resized bilinearly over the remaining factor, 8 / 2**len(decoder_channels).
    decoder_channels: tuple[int, ...] = (40, 16)
    head_kernel: int = 3
    # "replicate" (parameter-free, so weights carry over) makes the heads' convolution commute exactly
    # with the bilinear x2 before it: the export then runs it at the lower resolution (export.fold).
    head_padding: str = "zeros"
    cbam_reduction: int = 8
    dropout: float = 0.3
    activation: str = "mish"   # the DSCM's (training.layers.ACTIVATIONS); parameter-free, so weights carry over

    def __post_init__(self):
        # JSON gives lists back: store tuples so that configs compare and hash alike.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):
                object.__setattr__(self, f.name, tuple(value))
        if len(self.stem_channels) != 2 or len(self.stem_kernels) != 2:
            raise ValueError("stem_channels and stem_kernels need exactly two entries (the 9x9 and 5x5 convs)")
        if not 1 <= len(self.decoder_channels) <= 3:
            raise ValueError(f"decoder_channels needs 1 to 3 stages (1/8 -> at most 1/1), got {self.decoder_channels}")
        if self.use_bifpn and len(self.pyramid_channels) < 2:
            raise ValueError("BiFPN needs at least two pyramid_channels (three levels with the 1/8 one)")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.head_padding not in HEAD_PADDINGS:
            raise ValueError(f"head_padding must be one of {list(HEAD_PADDINGS)}, got {self.head_padding!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")

    @classmethod
    def from_overrides(cls, **overrides) -> ModelConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown model option(s) {unknown}; known: {sorted(known)}")
        return cls(**overrides)


class GraspNet(nn.Module):
    """stem -> [CBAM] -> [MCDM] -> [pyramid + BiFPN, merged back to 1/8] -> progressive upsampling
    -> dropout -> four heads. Returns (q, cos2, sin2, width), each N x 1 x H x W."""

    def __init__(self, config: ModelConfig = ModelConfig()):
        super().__init__()
        self.config = config
        conv = functools.partial(DSCM, activation=ACTIVATIONS[config.activation]) if config.use_dscm else ConvBNAct
        c0, c1 = config.stem_channels
        k0, k1 = config.stem_kernels
        self.stem = nn.Sequential(
            conv(config.in_channels, c0, k0, 2),
            conv(c0, c1, k1, 2),
            nn.MaxPool2d(2),
        )
        self.cbam = CBAM(c1, config.cbam_reduction) if config.use_cbam else nn.Identity()
        self.mcdm = MCDM(c1, c1) if config.use_mcdm else nn.Identity()

        width = c1
        if config.use_bifpn:
            levels = (c1, *config.pyramid_channels)
            self.pyramid = nn.ModuleList(conv(a, b, 3, 2) for a, b in zip(levels, levels[1:]))
            self.lateral = nn.ModuleList(
                nn.Identity() if c == config.bifpn_channels
                else nn.Sequential(nn.Conv2d(c, config.bifpn_channels, 1, bias=False),
                                   nn.BatchNorm2d(config.bifpn_channels))
                for c in levels
            )
            self.bifpn = BiFPN(config.bifpn_channels, len(levels), conv)
            width = config.bifpn_channels

        stages = []
        for out in config.decoder_channels:
            stages.append(UpsampleStage(width, out, conv))
            width = out
        self.decoder = nn.Sequential(*stages)
        self.dropout = nn.Dropout(config.dropout)
        self.heads = GraspHeads(width, config.head_kernel,
                                upsample=STEM_STRIDE // 2 ** len(config.decoder_channels),
                                padding_mode=config.head_padding)

    def _fuse_pyramid(self, x: torch.Tensor) -> torch.Tensor:
        levels = [x]
        for stage in self.pyramid:
            levels.append(stage(levels[-1]))
        outs = self.bifpn([lat(f) for lat, f in zip(self.lateral, levels)])
        # Every BiFPN output reaches the heads: coarse to fine, upsample and add (no parameters).
        y = outs[-1]
        for finer in reversed(outs[:-1]):
            y = F.interpolate(y, scale_factor=2.0, mode="bilinear", align_corners=False) + finer
        return y

    def forward(self, x: torch.Tensor):
        validate_input(x)
        x = self.mcdm(self.cbam(self.stem(x)))
        if self.config.use_bifpn:
            x = self._fuse_pyramid(x)
        return self.heads(self.dropout(self.decoder(x)))


def _graspnet(**flags) -> Callable[..., nn.Module]:
    def build(**overrides) -> nn.Module:
        return GraspNet(ModelConfig.from_overrides(**{**flags, **overrides}))
    return build


def _ablation(*modules: str) -> Callable[..., nn.Module]:
    flags = {f"use_{m}": m in modules for m in ("dscm", "cbam", "mcdm", "bifpn")}
    return _graspnet(**flags)


ARCHITECTURES: dict[str, Callable[..., nn.Module]] = {
    "cffgn": _ablation("dscm", "cbam", "mcdm", "bifpn"),
    "baseline": _ablation(),
    "baseline+dscm": _ablation("dscm"),
    "baseline+cbam": _ablation("cbam"),
    "baseline+mcdm": _ablation("mcdm"),
    "baseline+bifpn": _ablation("bifpn"),
    "baseline+cbam+mcdm": _ablation("cbam", "mcdm"),
    "baseline+cbam+bifpn": _ablation("cbam", "bifpn"),
    "baseline+mcdm+bifpn": _ablation("mcdm", "bifpn"),
    "baseline+cbam+mcdm+bifpn": _ablation("cbam", "mcdm", "bifpn"),
    "ggcnn": GGCNN,
    "grconvnet": GRConvNet,
}


def build_model(arch: str, **overrides) -> nn.Module:
    """The network named `arch` (a key of ARCHITECTURES), with constructor overrides."""
    if arch not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {arch!r}; known: {', '.join(ARCHITECTURES)}")
    try:
        return ARCHITECTURES[arch](**overrides)
    except TypeError as err:  # an override the reference constructors do not take
        raise ValueError(f"bad options for {arch!r}: {err}") from None


# ---------------------------------------------------------------------------------------- summary

def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def _layer_macs(module: nn.Module, inputs, output) -> int:
    if isinstance(module, nn.Conv2d):
        kh, kw = module.kernel_size
        return output.numel() * (module.in_channels // module.groups) * kh * kw
    if isinstance(module, nn.ConvTranspose2d):
        kh, kw = module.kernel_size
        return inputs[0].numel() * (module.out_channels // module.groups) * kh * kw
    if isinstance(module, nn.Linear):
        return output.numel() * module.in_features
    return 0


def layer_macs(model: nn.Module, height: int = CROP_SIZE, width: int = CROP_SIZE) -> dict[str, int]:
    """MACs of each Conv2d / ConvTranspose2d / Linear (by qualified name) for one 4 x H x W input,
    counted with forward hooks (a module run twice counts twice)."""
    macs: dict[str, int] = {}
    hooks = []
    for name, module in model.named_modules():
        if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            def hook(mod, inputs, output, name=name):
                macs[name] = macs.get(name, 0) + _layer_macs(mod, inputs, output)
            hooks.append(module.register_forward_hook(hook))
    was_training = model.training
    try:
        model.eval()
        with torch.no_grad():
            model(torch.zeros(1, len(CHANNELS), height, width))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    return macs


def count_macs(model: nn.Module, height: int = CROP_SIZE, width: int = CROP_SIZE) -> int:
    return sum(layer_macs(model, height, width).values())


def summary_rows(model: nn.Module, height: int, width: int, depth: int = 2) -> list[tuple[str, int, int]]:
    """(module name, trainable parameters, MACs) for each module at most `depth` levels deep."""
    macs = layer_macs(model, height, width)
    rows = []
    for name, module in model.named_modules():
        if not name or name.count(".") >= depth or isinstance(module, nn.Identity):
            continue  # Identity: a module the variant leaves out
        params = count_parameters(module)
        module_macs = sum(v for k, v in macs.items() if k == name or k.startswith(name + "."))
        rows.append((name, params, module_macs))
    return rows


def forward_latency_ms(model: nn.Module, height: int, width: int, runs: int = 20, threads: int | None = None) -> float:
    """Median wall time of one eager forward pass (batch 1, no grad, after 3 warm-up runs)."""
    previous = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        model.eval()
        x = torch.zeros(1, len(CHANNELS), height, width)
        with torch.no_grad():
            return median_ms(lambda: model(x), runs)
    finally:
        torch.set_num_threads(previous)


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.model", description=__doc__.splitlines()[0])
    parser.add_argument("--arch", default="cffgn", help=f"one of: {', '.join(ARCHITECTURES)}")
    parser.add_argument("--summary", action="store_true", help="per-module table of parameters and MACs")
    parser.add_argument("--json", action="store_true", help='print {"arch", "params", "macs"} only')
    parser.add_argument("--size", type=int, help=f"square input size (default {CROP_SIZE})")
    parser.add_argument("--height", type=int)
    parser.add_argument("--width", type=int)
    parser.add_argument("--depth", type=int, default=2, help="module nesting shown in the table (default 2)")
    parser.add_argument("--latency", action="store_true", help="also time the eager CPU forward pass (batch 1)")
    parser.add_argument("--threads", type=int, help="torch threads for --latency")
    args = parser.parse_args(argv)

    height = args.height or args.size or CROP_SIZE
    width = args.width or args.size or CROP_SIZE
    try:
        model = build_model(args.arch)
        validate_input(torch.zeros(1, len(CHANNELS), height, width))
    except ValueError as err:
        parser.error(str(err))
    params, macs = count_parameters(model), count_macs(model, height, width)
    latency = forward_latency_ms(model, height, width, threads=args.threads) if args.latency else None

    if args.json:
        out = {"arch": args.arch, "params": params, "macs": macs}
        if latency is not None:
            out["latency_ms"] = round(latency, 3)
        print(json.dumps(out))
        return 0
    if args.summary:
        print(f"{args.arch} at {height} x {width}")
        print(f"{'module':<40} {'params':>10} {'MMACs':>10}")
        for name, p, m in summary_rows(model, height, width, args.depth):
            indent = "  " * name.count(".")
            print(f"{indent + name:<40} {p:>10,} {m / 1e6:>10.2f}")
    print(f"{'total':<40} {params:>10,} {macs / 1e6:>10.2f}   ({macs / 1e9:.4f} GMAC)")
    if latency is not None:
        print(f"eager forward, batch 1: {latency:.2f} ms (median of 20)")
    return 0


if __name__ == "__main__":
    sys.exit(_main())
