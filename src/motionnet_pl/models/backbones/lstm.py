"""Convolutional LSTM encoder-decoder with skip connections, the recurrent baseline of the
paper's Table 1 (after Schreiber, Hoermann, Dietmayer, "Long-term occupancy grid prediction
using recurrent neural networks", ICRA 2019), used with MotionNet's heads (``model=lstm``).

The network is a U-Net whose every level holds a ConvLSTM, in the encoder and in the decoder.
Frames are fed oldest first; at each level the 2D convs run on all frames at once and only the
LSTM recursion steps through time. Decoder level ``l`` at frame ``t`` sees the upsampled output
of decoder level ``l + 1`` at frame ``t`` and the encoder's hidden state at level ``l`` and frame
``t`` (the skip connection). The features are the top decoder LSTM's hidden state after the
current (last) frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from motionnet_pl.models.blocks import ConvBnReLU2d, check_bev_input, conv_stack, per_frame


class ConvLSTM(nn.Module):
    """A ConvLSTM layer (Shi et al. 2015, without peepholes) run over a sequence.

    Gates ``i, f, o, g = conv3x3([x_t, h_{t-1}])``; ``c_t = sigmoid(f) c_{t-1} + sigmoid(i)
    tanh(g)``, ``h_t = sigmoid(o) tanh(c_t)``; ``h_0 = c_0 = 0``. The input part of the gate conv
    is applied to all frames at once, the hidden part step by step (the same conv, split).

    ``forward(x [B, T, C_in, H, W]) -> h [B, T, C_hidden, H, W]`` (the hidden state after each
    frame).
    """

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3):
        super().__init__()
        self.hidden_channels = hidden_channels
        pad = kernel_size // 2
        self.input_conv = nn.Conv2d(in_channels, 4 * hidden_channels, kernel_size, padding=pad)
        self.hidden_conv = nn.Conv2d(
            hidden_channels, 4 * hidden_channels, kernel_size, padding=pad, bias=False
        )
        with torch.no_grad():
            # Forget-gate bias 1: the usual start that lets the cell carry state early on.
            self.input_conv.bias[hidden_channels : 2 * hidden_channels].fill_(1.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gates_x = per_frame(self.input_conv, x)
        batch, frames, _, height, width = gates_x.shape
        h = gates_x.new_zeros(batch, self.hidden_channels, height, width)
        c = torch.zeros_like(h)
        hidden = []
        for t in range(frames):
            gates = gates_x[:, t] + self.hidden_conv(h)
            i, f, o, g = gates.chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            hidden.append(h)
        return torch.stack(hidden, dim=1)


class ConvLSTMEncoderDecoder(nn.Module):
    """Per-frame stem, then encoder levels (strided 2D convs + ConvLSTM), then decoder levels
    (nearest x2 upsampling, concatenation with the encoder's hidden states of that level, a 2D
    conv, a ConvLSTM).

    Args:
        in_channels: height bins ``Z`` of the BEV input.
        num_frames: input frames ``T`` (checked on input; any T >= 1 works).
        channels: widths of the levels, full resolution first; each further level halves H, W.
        convs_per_level: 2D convs of the stem and before each encoder LSTM.

    ``forward(bev [B, T, Z, H, W]) -> [B, channels[0], H, W]``; H and W divisible by
    ``2 ** (len(channels) - 1)``.
    """

    def __init__(
        self,
        in_channels: int = 13,
        num_frames: int = 5,
        channels: Sequence[int] = (32, 64, 128, 256),
        convs_per_level: int = 2,
    ):
        super().__init__()
        channels = tuple(int(c) for c in channels)
        if len(channels) < 1 or int(num_frames) < 1:
            raise ValueError(
                f"ConvLSTMEncoderDecoder needs channels and num_frames >= 1, got "
                f"channels={channels}, num_frames={num_frames}"
            )
        self.in_channels = in_channels
        self.num_frames = int(num_frames)
        self.channels = channels
        self.stem = conv_stack(in_channels, channels[0], convs_per_level)
        self.down = nn.ModuleList(
            conv_stack(c_in, c_out, convs_per_level, stride=2)
            for c_in, c_out in zip(channels[:-1], channels[1:], strict=True)
        )
        self.encoder = nn.ModuleList(ConvLSTM(c, c) for c in channels)
        # Decoder level l (deepest first) fuses channels[l + 1] (upsampled) with channels[l].
        self.fuse = nn.ModuleList(
            ConvBnReLU2d(deep + skip, skip)
            for deep, skip in zip(channels[:0:-1], channels[-2::-1], strict=True)
        )
        self.decoder = nn.ModuleList(ConvLSTM(c, c) for c in channels[-2::-1])

    @property
    def out_channels(self) -> int:
        """Channels of the output feature map."""
        return self.channels[0]

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """``bev [B, T, Z, H, W]`` (oldest frame first) -> features ``[B, C, H, W]``."""
        stride = 2 ** (len(self.channels) - 1)
        check_bev_input("ConvLSTMEncoderDecoder", bev, self.num_frames, self.in_channels, stride)
        x = per_frame(self.stem, bev)
        skips = [self.encoder[0](x)]
        for down, lstm in zip(self.down, self.encoder[1:], strict=True):
            skips.append(lstm(per_frame(down, skips[-1])))
        y = skips[-1]
        for fuse, lstm, skip in zip(self.fuse, self.decoder, reversed(skips[:-1]), strict=True):
            up = F.interpolate(y.flatten(0, 1), scale_factor=2.0, mode="nearest")
            y = lstm(per_frame(fuse, torch.cat((up.unflatten(0, y.shape[:2]), skip), dim=2)))
        return y[:, -1]
