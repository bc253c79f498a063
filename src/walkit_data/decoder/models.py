"""CNN decoders with channel-wise attention: ResNet-50 + SE (the study's) and a small fast default.

Both have the same shape: a convolutional backbone, a squeeze-and-excitation module re-weighting
the last convolutional feature maps, global average pooling and a 4-way linear layer (softmax in
the loss and at inference). `features()` returns the last convolutional maps, which grad-CAM uses.
No pretrained weights: everything is trained from scratch (He initialisation).
"""

from __future__ import annotations

from typing import Final

import torch
from torch import Tensor, nn

from walkit_data.decoder.errors import DecoderError

MODEL_NAMES: Final = ("fast", "resnet50")


class ChannelAttention(nn.Module):
    """Squeeze-and-excitation: per-channel weights from pooled features, multiplied back in.

    Args:
        channels: feature channels.
        reduction: bottleneck ratio of the two fully connected layers.
    """

    def __init__(self, channels: int, reduction: int = 16) -> None:
        super().__init__()
        hidden = max(channels // reduction, 4)
        self.fc1 = nn.Linear(channels, hidden)
        self.fc2 = nn.Linear(hidden, channels)

    def weights(self, x: Tensor) -> Tensor:
        """The channel descriptor vector, N×C in (0, 1)."""
        squeezed = x.mean(dim=(2, 3))
        return torch.sigmoid(self.fc2(torch.relu(self.fc1(squeezed))))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.weights(x)[:, :, None, None]


class AttentionClassifier(nn.Module):
    """Backbone → channel attention → global average pooling → linear (4 classes).

    Args:
        backbone: maps N×3×H×W to N×C×h×w.
        channels: C.
        n_classes: output classes.
        dropout: dropout before the linear layer.
        reduction: SE bottleneck ratio.
    """

    def __init__(
        self,
        backbone: nn.Module,
        channels: int,
        n_classes: int = 4,
        dropout: float = 0.2,
        reduction: int = 16,
    ) -> None:
        super().__init__()
        self.backbone = backbone
        self.attention = ChannelAttention(channels, reduction)
        self.dropout = nn.Dropout(dropout)
        self.fc = nn.Linear(channels, n_classes)
        _init_weights(self)

    def features(self, x: Tensor) -> Tensor:
        """The last convolutional feature maps (before attention), for grad-CAM."""
        out: Tensor = self.backbone(x)
        return out

    def head(self, features: Tensor) -> Tensor:
        """Logits from the last convolutional feature maps."""
        weighted = self.attention(features)
        pooled = weighted.mean(dim=(2, 3))
        out: Tensor = self.fc(self.dropout(pooled))
        return out

    def forward(self, x: Tensor) -> Tensor:
        return self.head(self.features(x))


def _conv_bn(cin: int, cout: int, kernel: int, stride: int, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, kernel // 2, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class Bottleneck(nn.Module):
    """The ResNet-50 bottleneck: 1×1 reduce, 3×3 (stride), 1×1 expand ×4, plus the shortcut."""

    expansion: Final = 4

    def __init__(self, cin: int, width: int, stride: int = 1) -> None:
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            # The "convolution block" of the study's figure 4.4: a projected shortcut.
            self.shortcut = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: Tensor) -> Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        result: Tensor = self.relu(out + self.shortcut(x))
        return result


def resnet50_backbone(blocks: tuple[int, int, int, int] = (3, 4, 6, 3)) -> nn.Sequential:
    """ResNet-50 without its top: stem (7×7/2, max-pool) and four bottleneck stages → 2048 maps."""
    layers: list[nn.Module] = [
        nn.Conv2d(3, 64, 7, 2, 3, bias=False),
        nn.BatchNorm2d(64),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(3, 2, 1),
    ]
    cin = 64
    for stage, (count, width) in enumerate(zip(blocks, (64, 128, 256, 512), strict=True)):
        for i in range(count):
            stride = 2 if (i == 0 and stage > 0) else 1
            layers.append(Bottleneck(cin, width, stride))
            cin = width * Bottleneck.expansion
    return nn.Sequential(*layers)


def fast_backbone(width: int = 32) -> nn.Sequential:
    """The fast default: five strided 3×3 conv stages and a depthwise-separable refinement.

    At 64×64 input it costs about 10 M multiply-adds, so a whole prediction stays far below the
    15 ms budget on two CPU cores.
    """
    w = width
    return nn.Sequential(
        _conv_bn(3, w // 2, 3, 2),  # /2
        _conv_bn(w // 2, w, 3, 2),  # /4
        _conv_bn(w, w, 3, 1),
        _conv_bn(w, 2 * w, 3, 2),  # /8
        _conv_bn(2 * w, 2 * w, 3, 1),
        _conv_bn(2 * w, 4 * w, 3, 2),  # /16
        _conv_bn(4 * w, 4 * w, 3, 1, groups=4 * w),  # depthwise
        _conv_bn(4 * w, 4 * w, 1, 1),  # pointwise
    )


def build_model(name: str, n_classes: int = 4, *, width: int = 32) -> AttentionClassifier:
    """A fresh, randomly initialised decoder.

    Args:
        name: "fast" (the default) or "resnet50".
        n_classes: output classes.
        width: channels of the fast model's first full stage (ignored by resnet50).

    Returns:
        The model in training mode.

    Raises:
        DecoderError: unknown name.
    """
    if name == "fast":
        return AttentionClassifier(fast_backbone(width), 4 * width, n_classes, reduction=8)
    if name == "resnet50":
        return AttentionClassifier(resnet50_backbone(), 2048, n_classes, reduction=16)
    raise DecoderError(f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")


def _init_weights(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    for m in module.modules():
        # Zero-init the last BN of each residual branch: a from-scratch ResNet trains more
        # stably when every block starts as the identity.
        if isinstance(m, Bottleneck):
            nn.init.zeros_(m.bn3.weight)


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
