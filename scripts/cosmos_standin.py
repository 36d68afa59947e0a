#!/usr/bin/env python3
"""Write a tiny TorchScript stand-in for a Cosmos continuous image tokenizer's `encoder.jit`.

It is no tokenizer: random weights (fixed seed), a few thousand parameters. It copies the one
trait of NVIDIA's Cosmos-Tokenizer encoders that makes ONNX export hard: a Haar-wavelet
patcher that builds its convolution kernels inside forward from the input's shape
(`g = x.shape[1]`, kernels repeated per channel, grouped convolutions with `groups=g`, a
`torch.ones` sized by the input, `(-1) ** arange` for the high-pass filter). After two Haar
levels (3 -> 48 channels at 1/4 size) one stride-2 convolution (two with --downsample 16) and a
1x1 convolution give the contract's 16 channels at 1/8 (1/16) size. Like the Cosmos jit files it returns a tuple whose first
element is the latent.

scripts/test_cosmos_export.sh uses it to test scripts/export_cosmos_encoder.py without the
real (large, licence-gated) Cosmos weights.

Usage: cosmos_standin.py --out DIR [--downsample 8|16]   (writes DIR/encoder.jit)
"""

import argparse
import os
import sys
from typing import List, Tuple

import torch
import torch.nn.functional as F


class HaarPatcher(torch.nn.Module):
    """Haar-wavelet patching with the kernels built at run time from x.shape, as Cosmos does."""

    def __init__(self, levels: int):
        super().__init__()
        self.register_buffer("wavelets", torch.tensor([0.7071067811865476, 0.7071067811865476]),
                             persistent=False)
        self.register_buffer("_arange", torch.arange(2), persistent=False)
        self.levels: List[int] = list(range(levels))

    def _dwt(self, x: torch.Tensor) -> torch.Tensor:
        h = self.wavelets
        n = h.shape[0]
        g = x.shape[1]
        hl = h.flip(0).reshape(1, 1, -1).repeat(g, 1, 1)
        hh = (h * ((-1) ** self._arange)).reshape(1, 1, -1).repeat(g, 1, 1)
        x = F.pad(x, pad=(n - 2, n - 1, n - 2, n - 1), mode="reflect")
        xl = F.conv2d(x, hl.unsqueeze(2), groups=g, stride=(1, 2))
        xh = F.conv2d(x, hh.unsqueeze(2), groups=g, stride=(1, 2))
        xll = F.conv2d(xl, hl.unsqueeze(3), groups=g, stride=(2, 1))
        xlh = F.conv2d(xl, hh.unsqueeze(3), groups=g, stride=(2, 1))
        xhl = F.conv2d(xh, hl.unsqueeze(3), groups=g, stride=(2, 1))
        xhh = F.conv2d(xh, hh.unsqueeze(3), groups=g, stride=(2, 1))
        # A per-channel gain sized by the input, as shape-derived as the kernels above.
        gain = torch.ones(1, 4 * g, 1, 1, dtype=x.dtype, device=x.device) / 2
        return torch.cat([xll, xlh, xhl, xhh], dim=1) * gain

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for _ in self.levels:
            x = self._dwt(x)
        return x


class StandInEncoder(torch.nn.Module):
    """[B,3,H,W] in [-1, 1] -> ([B,16,H/f,W/f] latent, [B] mean absolute latent), f = 8 or 16."""

    def __init__(self, downsample: int):
        super().__init__()
        self.patcher = HaarPatcher(levels=2)
        # Haar gives 4x; each stride-2 convolution another 2x.
        convs = [torch.nn.Conv2d(48, 32, kernel_size=3, stride=2, padding=1)]
        if downsample == 16:
            convs.append(torch.nn.Conv2d(32, 32, kernel_size=3, stride=2, padding=1))
        self.down = torch.nn.ModuleList(convs)
        self.quant = torch.nn.Conv2d(32, 16, kernel_size=1)

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        x = self.patcher(x)
        for conv in self.down:
            x = F.silu(conv(x))
        z = self.quant(x)
        return z, z.flatten(1).abs().mean(dim=1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder for encoder.jit")
    parser.add_argument("--downsample", type=int, choices=[8, 16], default=8,
                        help="8 (like CI8x8, default) or 16 (like CI16x16)")
    args = parser.parse_args()
    torch.manual_seed(0)
    model = torch.jit.script(StandInEncoder(args.downsample).eval())
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "encoder.jit")
    model.save(path)
    x = torch.rand(2, 3, 128, 128) * 2 - 1
    latent, _ = model(x)
    print(f"wrote {path}: [2, 3, 128, 128] -> {list(latent.shape)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
