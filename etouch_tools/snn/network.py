"""The 192 -> 128 LIF -> 4 LIF network for training (torch) and the CNN-1D baseline."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from etouch_tools import wellknown as wk
from etouch_tools.snn import lif


class SpikingNet(nn.Module):
    """Feed-forward SNN: one GEMM per layer over all steps, then the LIF scan (see `lif`)."""

    def __init__(self, n_in: int = wk.CANONICAL_FEATURES, n_hidden: int = 128, n_out: int = 4, *, beta: float = lif.BETA,
                 threshold: float = lif.THRESHOLD, alpha: float = lif.SURROGATE_ALPHA) -> None:
        super().__init__()
        self.fc1 = nn.Linear(n_in, n_hidden)
        self.fc2 = nn.Linear(n_hidden, n_out)
        self.beta, self.threshold, self.alpha = beta, threshold, alpha

    def forward(self, spikes_tbf: Any) -> tuple[Any, Any]:
        """(T, B, n_in) float spikes -> (output spike counts (B, n_out), hidden spikes (T, B, n_hidden))."""
        kw = {"beta": self.beta, "threshold": self.threshold, "alpha": self.alpha}
        hidden = lif.lif_train(self.fc1(spikes_tbf), **kw)
        out = lif.lif_train(self.fc2(hidden), **kw)
        return out.sum(0), hidden

    def arrays(self) -> dict[str, np.ndarray]:
        """Quantised float32 weights for saving and numpy inference."""
        return {
            "fc1.weight": lif.quantise(self.fc1.weight.detach().numpy()),
            "fc1.bias": lif.quantise(self.fc1.bias.detach().numpy()),
            "fc2.weight": lif.quantise(self.fc2.weight.detach().numpy()),
            "fc2.bias": lif.quantise(self.fc2.bias.detach().numpy()),
        }

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        with torch.no_grad():
            for name, param in self.named_parameters():
                param.copy_(torch.from_numpy(np.asarray(arrays[name], np.float32)))


class CNN1D(nn.Module):
    """Temporal CNN baseline on the same (B, T, 192) analog features, about the SNN's size."""

    def __init__(self, n_in: int = wk.CANONICAL_FEATURES, n_out: int = 4, channels: int = 32) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(n_in, channels, 3, padding=1)
        self.conv2 = nn.Conv1d(channels, channels, 3, padding=2, dilation=2)
        self.head = nn.Linear(channels, n_out)

    def forward(self, x_btf: Any) -> Any:
        x = x_btf.transpose(1, 2)
        x = torch.relu(self.conv1(x))
        x = torch.relu(self.conv2(x))
        return self.head(x.mean(dim=2))

    def macs(self, steps: int) -> int:
        c1, c2 = self.conv1, self.conv2
        return steps * (c1.in_channels * c1.out_channels * 3 + c2.in_channels * c2.out_channels * 3) + \
            self.head.in_features * self.head.out_features
