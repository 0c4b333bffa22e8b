"""Monodepth2's depth network in PyTorch, transcribed from its description (Godard et al., "Digging Into
Self-Supervised Monocular Depth Estimation", and its code's module names): the ResnetEncoder and the
DepthDecoder with the attribute names, so the state dict keys, that its trainer.save_model writes.

* ResnetEncoder(18): torchvision's resnet18 under `encoder.` (conv1, bn1, relu, maxpool, layer1-4 of two
  BasicBlocks each, a conv+bn `downsample` on the first block of layers 2-4, the unused `fc` classifier); the
  input is normalised as (x - 0.45) / 0.225 inside the encoder; features are relu(bn1(conv1)) and layer1-4.
* DepthDecoder: num_ch_dec = [16, 32, 64, 128, 256]; for i = 4..0, upconv(i, 0) (ConvBlock: reflection-padded
  3x3 conv + ELU), nearest x2 upsampling, the skip from encoder feature i-1 (i > 0), upconv(i, 1); dispconv(s)
  (reflection-padded 3x3 conv) + sigmoid at scales 0-3. Its `decoder` ModuleList holds the convs in the order
  upconv(4,0), upconv(4,1), ..., upconv(0,1), dispconv(0..3).

Needs only torch (no torchvision).
"""

from collections import OrderedDict

import torch
import torch.nn as nn
import torch.nn.functional as F

NUM_CH_ENC = [64, 64, 128, 256, 512]
NUM_CH_DEC = [16, 32, 64, 128, 256]


class BasicBlock(nn.Module):
    def __init__(self, c_in, c_out, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out)
            )

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """torchvision's resnet18 layout, for `input_frames` stacked RGB frames."""

    def __init__(self, input_frames=1):
        super().__init__()
        self.conv1 = nn.Conv2d(3 * input_frames, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        layers = []
        c_in = 64
        for i, c_out in enumerate(NUM_CH_ENC[1:]):
            stride = 1 if i == 0 else 2
            layers.append(nn.Sequential(BasicBlock(c_in, c_out, stride), BasicBlock(c_out, c_out, 1)))
            c_in = c_out
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(512, 1000)


class ResnetEncoder(nn.Module):
    def __init__(self, input_frames=1):
        super().__init__()
        self.num_ch_enc = NUM_CH_ENC
        self.encoder = ResNet18(input_frames)

    def forward(self, image):
        e = self.encoder
        x = (image - 0.45) / 0.225
        features = [e.relu(e.bn1(e.conv1(x)))]
        features.append(e.layer1(e.maxpool(features[-1])))
        features.append(e.layer2(features[-1]))
        features.append(e.layer3(features[-1]))
        features.append(e.layer4(features[-1]))
        return features


class Conv3x3(nn.Module):
    def __init__(self, c_in, c_out):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(c_in, c_out, 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    def __init__(self, c_in, c_out):
        super().__init__()
        self.conv = Conv3x3(c_in, c_out)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    def __init__(self, num_ch_enc=NUM_CH_ENC, scales=range(4), num_output_channels=1):
        super().__init__()
        self.scales = list(scales)
        self.convs = OrderedDict()
        for i in range(4, -1, -1):
            c_in = num_ch_enc[-1] if i == 4 else NUM_CH_DEC[i + 1]
            self.convs[("upconv", i, 0)] = ConvBlock(c_in, NUM_CH_DEC[i])
            c_in = NUM_CH_DEC[i] + (num_ch_enc[i - 1] if i > 0 else 0)
            self.convs[("upconv", i, 1)] = ConvBlock(c_in, NUM_CH_DEC[i])
        for s in self.scales:
            self.convs[("dispconv", s)] = Conv3x3(NUM_CH_DEC[s], num_output_channels)
        self.decoder = nn.ModuleList(list(self.convs.values()))

    def forward(self, features, activation=torch.sigmoid):
        outputs = {}
        x = features[-1]
        for i in range(4, -1, -1):
            x = self.convs[("upconv", i, 0)](x)
            x = [F.interpolate(x, scale_factor=2, mode="nearest")]
            if i > 0:
                x.append(features[i - 1])
            x = self.convs[("upconv", i, 1)](torch.cat(x, 1))
            if i in self.scales:
                outputs[("disp", i)] = activation(self.convs[("dispconv", i)](x))
        return outputs


def disp_to_depth(disp, min_depth=0.1, max_depth=100.0):
    """Monodepth2's conversion of the sigmoid output: scaled disparity and depth = 1 / scaled."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    scaled = min_disp + (max_disp - min_disp) * disp
    return scaled, 1.0 / scaled
