"""The semi-ResNeXt-Unet of the VeniBot paper (Table I), in PyTorch.

Input: one grey channel, 64×64 (frames of 70×70 are resized first, see
:func:`app.segmentation.augment.resize_frames`). Output: two-channel logits, 64×64;
``softmax(logits, dim=1)[:, 1]`` is the per-pixel vein probability.

Stage by stage (Table I), output size and channels::

    conv1     3×3, 64, stride 2                               32×32 × 64
    conv2     3×3 max-pool stride 2, then 3 ResNeXt blocks
              [1×1 128; 3×3 128 C=32; 1×1 256]                16×16 × 256
    conv3     3 ResNeXt blocks [1×1 256; 3×3 256 C=32; 1×1 512],
              the first with stride 2                          8×8 × 512
    deconv4   3×3 transposed, 256, stride 2                   16×16 × 256
    conv5     concatenate conv2 (512 ch), 3×3 256             16×16 × 256
    conv6     3×3 256                                         16×16 × 256
    deconv7   3×3 transposed, 128, stride 2                   32×32 × 128
    conv8     concatenate conv1 (192 ch), 3×3 128             32×32 × 128
    conv9     3×3 128                                         32×32 × 128
    deconv10  3×3 transposed, 64, stride 2                    64×64 × 64
    conv11    concatenate the input (65 ch), 3×3 64           64×64 × 64
    conv12    3×3 64                                          64×64 × 64
    conv13    3×3 2 (logits, no activation)                   64×64 × 2

Table I does not say what conv11 concatenates with: the encoder has no 64×64 feature map,
so the skip at full resolution is the input image itself (the only 64×64 tensor). Every
convolution except conv13 is followed by batch normalisation and ReLU, as in ResNeXt.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn

from app.segmentation.architecture import ARCHITECTURE, ARCHITECTURE_VERSION, INPUT_SIZE_PX  # noqa: F401

#: Number of output channels (background, vein).
NUM_CLASSES = 2
#: ResNeXt cardinality (groups of the 3×3 convolution).
CARDINALITY = 32

#: Stage names in forward order, with the (channels, side_px) each produces for a 64×64 input.
STAGE_SHAPES: OrderedDict[str, tuple[int, int]] = OrderedDict(
    [
        ("conv1", (64, 32)),
        ("conv2", (256, 16)),
        ("conv3", (512, 8)),
        ("deconv4", (256, 16)),
        ("conv5", (256, 16)),
        ("conv6", (256, 16)),
        ("deconv7", (128, 32)),
        ("conv8", (128, 32)),
        ("conv9", (128, 32)),
        ("deconv10", (64, 64)),
        ("conv11", (64, 64)),
        ("conv12", (64, 64)),
        ("conv13", (NUM_CLASSES, 64)),
    ]
)


def _conv_bn_relu(in_ch: int, out_ch: int, kernel: int = 3, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, kernel, stride=stride, padding=kernel // 2, groups=groups, bias=False),
        nn.BatchNorm2d(out_ch),
        nn.ReLU(inplace=True),
    )


def _deconv_bn_relu(in_ch: int, out_ch: int) -> nn.Sequential:
    # 3×3 transposed convolution, stride 2: padding 1 + output_padding 1 doubles the side exactly.
    return nn.Sequential(
        nn.ConvTranspose2d(in_ch, out_ch, 3, stride=2, padding=1, output_padding=1, bias=False),
        nn.BatchNorm2d(out_ch),
        nn.ReLU(inplace=True),
    )


class ResNeXtBottleneck(nn.Module):
    """ResNeXt bottleneck block [1×1 width; 3×3 width, C groups; 1×1 out_ch] with a residual.

    Parameters
    ----------
    in_ch, width, out_ch : int
        Input, inner and output channels.
    stride : int
        Stride of the grouped 3×3 convolution (2 halves the side).
    cardinality : int
        Number of groups of the 3×3 convolution; must divide ``width``.
    """

    def __init__(self, in_ch: int, width: int, out_ch: int, stride: int = 1, cardinality: int = CARDINALITY):
        super().__init__()
        if width % cardinality:
            raise ValueError(f"ResNeXt width {width} is not divisible by cardinality {cardinality}")
        self.reduce = _conv_bn_relu(in_ch, width, kernel=1)
        self.grouped = _conv_bn_relu(width, width, kernel=3, stride=stride, groups=cardinality)
        self.expand = nn.Sequential(nn.Conv2d(width, out_ch, 1, bias=False), nn.BatchNorm2d(out_ch))
        if in_ch != out_ch or stride != 1:
            self.shortcut: nn.Module = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False), nn.BatchNorm2d(out_ch)
            )
        else:
            self.shortcut = nn.Identity()
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(self.expand(self.grouped(self.reduce(x))) + self.shortcut(x))


class SemiResNeXtUnet(nn.Module):
    """ResNeXt-Unet of Table I (the network of semi-ResNeXt-Unet).

    The constructor takes no arguments on purpose: Table I fixes every size, and the
    weights metadata identifies the architecture by :data:`ARCHITECTURE` and
    :data:`ARCHITECTURE_VERSION` alone.

    ``forward(x)`` takes ``(B, 1, 64, 64)`` float images scaled to [0, 1] and returns
    ``(B, 2, 64, 64)`` logits.
    """

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = _conv_bn_relu(1, 64, stride=2)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        self.conv2 = nn.Sequential(
            ResNeXtBottleneck(64, 128, 256),
            ResNeXtBottleneck(256, 128, 256),
            ResNeXtBottleneck(256, 128, 256),
        )
        self.conv3 = nn.Sequential(
            ResNeXtBottleneck(256, 256, 512, stride=2),
            ResNeXtBottleneck(512, 256, 512),
            ResNeXtBottleneck(512, 256, 512),
        )
        self.deconv4 = _deconv_bn_relu(512, 256)
        self.conv5 = _conv_bn_relu(256 + 256, 256)
        self.conv6 = _conv_bn_relu(256, 256)
        self.deconv7 = _deconv_bn_relu(256, 128)
        self.conv8 = _conv_bn_relu(128 + 64, 128)
        self.conv9 = _conv_bn_relu(128, 128)
        self.deconv10 = _deconv_bn_relu(128, 64)
        self.conv11 = _conv_bn_relu(64 + 1, 64)
        self.conv12 = _conv_bn_relu(64, 64)
        self.conv13 = nn.Conv2d(64, NUM_CLASSES, 3, padding=1)

    def forward_stages(self, x: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
        """Run the network and return every stage's output, keyed as in :data:`STAGE_SHAPES`."""
        out: OrderedDict[str, torch.Tensor] = OrderedDict()
        c1 = out["conv1"] = self.conv1(x)
        c2 = out["conv2"] = self.conv2(self.pool(c1))
        c3 = out["conv3"] = self.conv3(c2)
        d4 = out["deconv4"] = self.deconv4(c3)
        c5 = out["conv5"] = self.conv5(torch.cat([d4, c2], dim=1))
        c6 = out["conv6"] = self.conv6(c5)
        d7 = out["deconv7"] = self.deconv7(c6)
        c8 = out["conv8"] = self.conv8(torch.cat([d7, c1], dim=1))
        c9 = out["conv9"] = self.conv9(c8)
        d10 = out["deconv10"] = self.deconv10(c9)
        c11 = out["conv11"] = self.conv11(torch.cat([d10, x], dim=1))
        c12 = out["conv12"] = self.conv12(c11)
        out["conv13"] = self.conv13(c12)
        return out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c1 = self.conv1(x)
        c2 = self.conv2(self.pool(c1))
        c3 = self.conv3(c2)
        c6 = self.conv6(self.conv5(torch.cat([self.deconv4(c3), c2], dim=1)))
        c9 = self.conv9(self.conv8(torch.cat([self.deconv7(c6), c1], dim=1)))
        c12 = self.conv12(self.conv11(torch.cat([self.deconv10(c9), x], dim=1)))
        return self.conv13(c12)


def vein_probability(logits: torch.Tensor) -> torch.Tensor:
    """Per-pixel vein probability ``(B, H, W)`` from ``(B, 2, H, W)`` logits (softmax, channel 1)."""
    return torch.softmax(logits.float(), dim=1)[:, 1]


def build_model() -> SemiResNeXtUnet:
    """A freshly initialised :class:`SemiResNeXtUnet` (Kaiming init for convolutions)."""
    model = SemiResNeXtUnet()
    for m in model.modules():
        if isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
    return model


def multiply_accumulates(model: nn.Module, side_px: int = INPUT_SIZE_PX, in_channels: int = 1) -> int:
    """Multiply-accumulates of the convolutions in one forward pass of a single image.

    A convolution costs ``output pixels x out channels x k_h x k_w x in channels / groups``;
    a transposed convolution ``input pixels x in channels x k_h x k_w x out channels /
    groups``. Batch norms, activations and pooling are not counted (~0.1 % here).
    """
    total = 0

    def count(module: nn.Module, inputs: tuple[torch.Tensor, ...], output: torch.Tensor) -> None:
        nonlocal total
        kernel = module.kernel_size[0] * module.kernel_size[1]
        if isinstance(module, nn.ConvTranspose2d):
            total += inputs[0].numel() * kernel * module.out_channels // module.groups
        else:
            total += output.numel() * kernel * module.in_channels // module.groups

    hooks = [m.register_forward_hook(count) for m in model.modules() if isinstance(m, nn.Conv2d | nn.ConvTranspose2d)]
    try:
        with torch.no_grad():
            model(torch.zeros(1, in_channels, side_px, side_px))
    finally:
        for h in hooks:
            h.remove()
    return total
