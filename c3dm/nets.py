"""Networks shared by every policy: a ResNet-18-family image encoder and MLP heads.

* :class:`Encoder`: ResNet-18 layout (4 stages of 2 basic blocks) with configurable widths,
  GroupNorm instead of BatchNorm (batches mix windows of every scale), no pretraining; a
  stride-2 3x3 stem without max-pool (inputs are small: 64-96 px); the last feature map is
  flattened (not pooled, so position survives) and passed through an MLP with two hidden
  layers. Default widths 16-32-64-128 train at a few hundred images/s on 2 CPU cores.
  ``bf16 = True`` (the ``precision: bf16`` setting) runs the convolutional stages under
  bfloat16 autocast (oneDNN's AMX / AVX-512 BF16 kernels) and returns fp32 features; the MLP
  stays fp32.
* :class:`SkipMLP`: 4 fully connected layers with ReLU, each hidden layer also seeing the
  input (skip connections), used as the denoiser eps_theta and the other heads.
"""

from __future__ import annotations

import torch
from torch import nn


def _norm(ch: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, ch // 4) or 1, ch)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.n1 = _norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.n2 = _norm(cout)
        self.short = None
        if stride != 1 or cin != cout:
            self.short = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _norm(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.n1(self.conv1(x)))
        y = self.n2(self.conv2(y))
        return torch.relu(y + (x if self.short is None else self.short(x)))


class Encoder(nn.Module):
    """Image ``(B, C, S, S)`` -> embedding ``(B, embed)``."""

    def __init__(self, in_ch: int, size: int, widths: tuple[int, ...] = (16, 32, 64, 128),
                 hidden: int = 256, embed: int = 256):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(in_ch, widths[0], 3, 2, 1, bias=False),
                                  _norm(widths[0]), nn.ReLU())
        blocks, cin = [], widths[0]
        for i, w in enumerate(widths):
            blocks += [BasicBlock(cin, w, 1 if i == 0 else 2), BasicBlock(w, w, 1)]
            cin = w
        self.blocks = nn.Sequential(*blocks)
        with torch.no_grad():
            flat = self.blocks(self.stem(torch.zeros(1, in_ch, size, size))).numel()
        self.mlp = nn.Sequential(nn.Flatten(), nn.Linear(flat, hidden), nn.ReLU(),
                                 nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, embed))
        self.bf16 = False

    def autocast(self):
        """The convolutions' arithmetic: bfloat16 autocast when ``bf16``, else a no-op."""
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The last stage's feature map, fp32."""
        with self.autocast():
            return self.blocks(self.stem(x)).float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.features(x))


class SkipMLP(nn.Module):
    """4 linear layers, ReLU, the input concatenated into every hidden layer."""

    def __init__(self, din: int, dout: int, hidden: int = 256):
        super().__init__()
        self.l1 = nn.Linear(din, hidden)
        self.l2 = nn.Linear(hidden + din, hidden)
        self.l3 = nn.Linear(hidden + din, hidden)
        self.l4 = nn.Linear(hidden + din, dout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.l1(x))
        h = torch.relu(self.l2(torch.cat([h, x], -1)))
        h = torch.relu(self.l3(torch.cat([h, x], -1)))
        return self.l4(torch.cat([h, x], -1))
