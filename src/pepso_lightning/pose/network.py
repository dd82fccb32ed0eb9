"""URSONet-style pose network: torchvision backbone, bottleneck conv, location and orientation heads.

Layout (Proenca & Gao 2020): backbone without global pooling and classifier -> one 3x3
stride-2 "bottleneck" convolution (+ optional BatchNorm) + ReLU -> flatten -> two heads, each
one ``FC(head_width) + ReLU`` and an output layer: location ``FC(3)`` (metres) and orientation
``FC(N**3)`` bin logits (soft classification) or ``FC(4)`` L2-normalised (regression).

The network takes ``[B, 3, H, W]`` images in ``[0, 1]`` and applies the ImageNet mean/std
normalisation itself, so the normalisation travels with the (ImageNet-initialised) backbone.

Slack input (PE-PSO, Eq. 6 of Kamsing et al. 2025): with ``slack_input=True`` each sample's
slack value, multiplied by ``slack_scale``, is concatenated to its flattened features before
both heads' FC layers (one extra input feature). The caller passes zeros for "no slack".
"""

from __future__ import annotations

from collections import OrderedDict

import torch
import torchvision
from torch import Tensor, nn
from torchvision.models.resnet import BasicBlock

__all__ = ["BACKBONES", "build_backbone", "PoseNet"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

_RESNETS = ("resnet18", "resnet34", "resnet50", "resnet101")
#: Names accepted by :func:`build_backbone`.
BACKBONES = (*_RESNETS, "mobilenet_v3_small", "resnet18_half")


def _half_width_resnet18() -> nn.Sequential:
    # ResNet-18 layout at half the channel widths (32-64-128-256), about 2.8 M parameters: a
    # cheap CPU backbone with no torchvision weights (train from scratch or load our own).
    widths = (32, 64, 128, 256)
    layers: list[tuple[str, nn.Module]] = [
        ("conv1", nn.Conv2d(3, widths[0], kernel_size=7, stride=2, padding=3, bias=False)),
        ("bn1", nn.BatchNorm2d(widths[0])),
        ("relu", nn.ReLU(inplace=True)),
        ("maxpool", nn.MaxPool2d(kernel_size=3, stride=2, padding=1)),
    ]
    in_channels = widths[0]
    for index, width in enumerate(widths):
        stride = 1 if index == 0 else 2
        downsample = None
        if stride != 1 or in_channels != width:
            downsample = nn.Sequential(
                nn.Conv2d(in_channels, width, kernel_size=1, stride=stride, bias=False), nn.BatchNorm2d(width)
            )
        blocks = [BasicBlock(in_channels, width, stride, downsample), BasicBlock(width, width)]
        layers.append((f"layer{index + 1}", nn.Sequential(*blocks)))
        in_channels = width
    return nn.Sequential(OrderedDict(layers))


def build_backbone(name: str) -> tuple[nn.Module, int]:
    """A randomly initialised backbone without global pooling and classifier, and its output channels.

    The state dict keys are those of the torchvision model (``conv1.weight``, ``layer1.0...``
    for ResNets, ``features.0.0.weight`` for MobileNet), so torchvision weights load unchanged.

    >>> net, channels = build_backbone("resnet18")
    >>> channels, net(torch.zeros(1, 3, 64, 64)).shape
    (512, torch.Size([1, 512, 2, 2]))
    """
    if name in _RESNETS:
        model = getattr(torchvision.models, name)(weights=None)
        names = ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4")
        backbone = nn.Sequential(OrderedDict((n, getattr(model, n)) for n in names))
        channels = model.fc.in_features
    elif name == "mobilenet_v3_small":
        model = torchvision.models.mobilenet_v3_small(weights=None)
        backbone = nn.Sequential(OrderedDict(features=model.features))
        channels = model.features[-1].out_channels
    elif name == "resnet18_half":
        backbone = _half_width_resnet18()
        channels = 256
    else:
        raise ValueError(f"backbone must be one of {BACKBONES}, got {name!r}")
    return backbone, channels


class PoseNet(nn.Module):
    """Backbone + bottleneck + location and orientation heads (see the module docstring).

    Args:
        backbone: one of :data:`BACKBONES`.
        image_size: ``(width, height)`` of the input images; fixes the flattened feature size.
        bottleneck_width: output channels of the 3x3 stride-2 bottleneck convolution.
        bottleneck_batch_norm: put a BatchNorm between the bottleneck conv and its ReLU.
        head_width: width of each head's hidden FC layer.
        orientation_outputs: ``N**3`` logits for soft classification, 4 for regression.
        slack_input: add one input feature (the scaled slack) to both heads.
        slack_scale: factor applied to the slack before it enters the heads.

    ``forward(image, slack=None)`` returns ``(position [B, 3], orientation [B, K])``; for
    ``orientation_outputs == 4`` the orientation is L2-normalised. ``slack=None`` with
    ``slack_input=True`` feeds zeros.

    >>> net = PoseNet("mobilenet_v3_small", image_size=(64, 48), orientation_outputs=4, slack_input=True)
    >>> position, orientation = net(torch.rand(2, 3, 48, 64), slack=torch.tensor([1.0, -3.0]))
    >>> position.shape, orientation.shape, net.feature_size
    (torch.Size([2, 3]), torch.Size([2, 4]), 32)
    """

    mean: Tensor
    std: Tensor

    def __init__(
        self,
        backbone: str = "resnet50",
        image_size: tuple[int, int] = (640, 480),
        bottleneck_width: int = 32,
        bottleneck_batch_norm: bool = False,
        head_width: int = 1024,
        orientation_outputs: int = 24**3,
        slack_input: bool = False,
        slack_scale: float = 0.05,
        bottleneck_activation: str = "relu",
        orientation_activation: str = "none",
    ) -> None:
        super().__init__()
        if bottleneck_activation not in ("relu", "none"):
            raise ValueError(f"bottleneck_activation must be 'relu' or 'none', got {bottleneck_activation!r}")
        if orientation_activation not in ("relu", "none"):
            raise ValueError(f"orientation_activation must be 'relu' or 'none', got {orientation_activation!r}")
        if len(image_size) != 2 or min(image_size) < 1:
            raise ValueError(f"image_size must be (width, height) of positive ints, got {image_size!r}")
        for arg, value in (("bottleneck_width", bottleneck_width), ("head_width", head_width)):
            if value < 1:
                raise ValueError(f"{arg} must be >= 1, got {value!r}")
        if orientation_outputs < 4:
            raise ValueError(f"orientation_outputs must be >= 4, got {orientation_outputs!r}")
        self.backbone_name = backbone
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.slack_input = bool(slack_input)
        self.slack_scale = float(slack_scale)
        self.orientation_outputs = int(orientation_outputs)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.backbone, channels = build_backbone(backbone)
        bottleneck: list[nn.Module] = [
            nn.Conv2d(channels, bottleneck_width, 3, stride=2, padding=1, bias=not bottleneck_batch_norm)
        ]
        if bottleneck_batch_norm:
            bottleneck.append(nn.BatchNorm2d(bottleneck_width))
        if bottleneck_activation == "relu":  # UrsoNet's bottleneck_layer is linear ("none")
            bottleneck.append(nn.ReLU(inplace=True))
        self.bottleneck = nn.Sequential(*bottleneck)
        self.feature_size = self._flattened_size()
        head_in = self.feature_size + (1 if self.slack_input else 0)
        self.position_head = nn.Sequential(
            nn.Linear(head_in, head_width), nn.ReLU(inplace=True), nn.Linear(head_width, 3)
        )
        orientation_layers: list[nn.Module] = [
            nn.Linear(head_in, head_width),
            nn.ReLU(inplace=True),
            nn.Linear(head_width, self.orientation_outputs),
        ]
        if orientation_activation == "relu" and self.orientation_outputs != 4:
            # UrsoNet's ori_final is Dense(N^3, activation='relu') before the softmax (bins only; its
            # quaternion regression output is linear).
            orientation_layers.append(nn.ReLU())
        self.orientation_head = nn.Sequential(*orientation_layers)

    @torch.no_grad()
    def _flattened_size(self) -> int:
        # A dry run on the meta device: exact for any backbone, costs no compute, touches no BN stats.
        # Two images, not one: a training-mode BatchNorm refuses one value per channel (1x1 maps).
        width, height = self.image_size
        features = nn.Sequential(self.backbone, self.bottleneck)
        try:
            meta = torch.func.functional_call(
                features,
                {k: v.to("meta") for k, v in features.state_dict(keep_vars=True).items()},
                (torch.zeros(2, 3, height, width, device="meta"),),
            )
            return int(meta[0].numel())
        except (RuntimeError, NotImplementedError):  # pragma: no cover - fallback for ops without meta kernels
            was_training = features.training
            features.eval()
            out = features(torch.zeros(1, 3, height, width))
            features.train(was_training)
            return int(out[0].numel())

    def features(self, image: Tensor) -> Tensor:
        """Flattened bottleneck features ``[B, feature_size]`` of ``[0, 1]`` images."""
        if image.shape[-2:] != (self.image_size[1], self.image_size[0]):
            raise ValueError(
                f"image has size (H, W) = {tuple(image.shape[-2:])}, but the network was built for "
                f"image_size (width, height) = {self.image_size}"
            )
        x = (image - self.mean) / self.std
        return torch.flatten(self.bottleneck(self.backbone(x)), 1)

    def forward(self, image: Tensor, slack: Tensor | None = None) -> tuple[Tensor, Tensor]:
        features = self.features(image)
        if self.slack_input:
            if slack is None:
                slack = features.new_zeros(features.shape[0])
            if slack.shape != (features.shape[0],):
                raise ValueError(f"slack must have shape [B] = [{features.shape[0]}], got {tuple(slack.shape)}")
            features = torch.cat((features, (slack.to(features.dtype) * self.slack_scale).unsqueeze(1)), dim=1)
        position = self.position_head(features)
        orientation = self.orientation_head(features)
        if self.orientation_outputs == 4:
            orientation = nn.functional.normalize(orientation.float(), dim=1)  # float32 under autocast
        return position, orientation

    def batch_norm_modules(self) -> list[nn.modules.batchnorm._BatchNorm]:
        """The backbone's BatchNorm layers (what ``freeze_bn`` freezes)."""
        return [m for m in self.backbone.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
