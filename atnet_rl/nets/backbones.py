"""Convolutional backbones that return their intermediate feature maps by name.

Three backbones feed AT-Net and the TCN baseline:

- ``"inception_v3"``: torchvision's Inception-v3 up to ``Mixed_5d`` (288 channels, 35x35 for a
  299 px input), the paper's and the TCN reference's choice. Inputs are scaled from [0, 1] to
  [-1, 1], the range the TF weights and torchvision's port (``transform_input=False``) expect.
- ``"resnet18"``: torchvision's ResNet-18 up to ``layer2`` (128 channels, stride 8: 28x28 for
  224 px, the same resolution class as Inception's ``Mixed_5d``), for the paper's "Resnet"
  ablation. Inputs get the ImageNet mean/std normalisation.
- ``"small"``: four conv-BN-ReLU blocks (128 channels, stride 8: 8x8 for 64 px) that train from
  scratch on a CPU at 64 to 128 px. Inputs are scaled to [-1, 1].

ImageNet weights come only from a local file the caller names (``pretrained=path``); nothing is
ever downloaded. The file is a torchvision state dict of the *whole* classifier (for example
torchvision's ``inception_v3_google-0cc3c7bd.pth`` or ``resnet18-f37072fd.pth``, or a
``model.state_dict()`` saved by the user); the layers past the kept ones are ignored. For
``"small"`` the file is a state dict of the :class:`SmallBackbone` itself.

Examples:
    >>> import torch
    >>> backbone = build_backbone("small")
    >>> taps = backbone(torch.rand(2, 3, 64, 64))
    >>> list(taps), tuple(taps[backbone.output_tap].shape), backbone.feature_size(64)
    (['block1', 'block2', 'block3', 'block4'], (2, 128, 8, 8), 8)
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import torch
import torchvision
from torch import nn

from atnet_rl.config import MissingFileError
from atnet_rl.nets.checkpoint import load_weights

BACKBONES = ("small", "inception_v3", "resnet18")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def conv_bn_relu(in_channels: int, out_channels: int, stride: int = 1) -> nn.Sequential:
    """3x3 convolution (padding 1, no bias) followed by batch norm and ReLU."""
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


def conv_output_size(size: int, kernel: int, stride: int = 1, padding: int = 0) -> int:
    """Side of a square map after a convolution or pooling layer."""
    return (size + 2 * padding - kernel) // stride + 1


class Backbone(nn.Module):
    """A feature extractor whose forward returns ``{tap name: feature map}``, in depth order.

    Subclasses set ``tap_channels`` (channels per tap) and ``output_tap`` (the deepest tap, what a
    head consumes), and implement ``feature_size`` and ``features``. The backbone owns its input
    normalisation: :meth:`forward` takes images in [0, 1].
    """

    tap_channels: dict[str, int]
    output_tap: str

    @property
    def out_channels(self) -> int:
        """Channels of the output tap."""
        return self.tap_channels[self.output_tap]

    def feature_size(self, image_size: int) -> int:
        """Side of the output tap's map for a square ``image_size`` input (< 1: too small)."""
        raise NotImplementedError

    def normalize(self, images: torch.Tensor) -> torch.Tensor:
        """Map images from [0, 1] to the range the backbone's weights expect ([-1, 1] here)."""
        return images * 2.0 - 1.0

    def features(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """The named taps of a normalised batch."""
        raise NotImplementedError

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """Images [B, 3, H, W] in [0, 1] -> ``{tap: [B, C_tap, h, w]}``."""
        return self.features(self.normalize(images))


def _load_pretrained(model: nn.Module, path: str | os.PathLike, kept: tuple[str, ...]) -> None:
    """Load a torchvision state dict from a local file into ``model``; only ``kept`` must be there.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a state dict of this architecture, or lacks a kept layer.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(
            f"pretrained weights file {path} does not exist (expected a local torchvision state "
            f"dict of {type(model).__name__}; weights are never downloaded)"
        )
    state = load_weights(path, "pretrained weights file")
    if not isinstance(state, Mapping) or not all(
        isinstance(value, torch.Tensor) for value in state.values()
    ):
        raise ValueError(
            f"{path}: expected a state dict (name -> tensor) of {type(model).__name__}"
        )
    result = model.load_state_dict(state, strict=False)
    missing = [key for key in result.missing_keys if key.split(".")[0] in kept]
    if result.unexpected_keys or missing:
        raise ValueError(
            f"{path} is not a {type(model).__name__} state dict: missing {missing[:5]}, "
            f"unexpected {result.unexpected_keys[:5]}"
        )


class InceptionV3Backbone(Backbone):
    """torchvision Inception-v3 up to ``Mixed_5d``; taps ``Conv2d_2b_3x3`` (64 ch),
    ``Conv2d_4a_3x3`` (192), ``Mixed_5b`` (256), ``Mixed_5c`` (288), ``Mixed_5d`` (288).

    Args:
        pretrained: local file with a torchvision ``Inception3`` state dict, or None for random
            weights.

    Examples:
        >>> InceptionV3Backbone().feature_size(299)
        35
    """

    layers = (
        "Conv2d_1a_3x3", "Conv2d_2a_3x3", "Conv2d_2b_3x3", "maxpool1",
        "Conv2d_3b_1x1", "Conv2d_4a_3x3", "maxpool2", "Mixed_5b", "Mixed_5c", "Mixed_5d",
    )  # fmt: skip
    tap_channels = {
        "Conv2d_2b_3x3": 64, "Conv2d_4a_3x3": 192, "Mixed_5b": 256, "Mixed_5c": 288,
        "Mixed_5d": 288,
    }  # fmt: skip
    output_tap = "Mixed_5d"

    def __init__(self, pretrained: str | os.PathLike | None = None) -> None:
        super().__init__()
        full = torchvision.models.inception_v3(
            weights=None, aux_logits=True, transform_input=False, init_weights=False
        )
        if pretrained is not None:
            _load_pretrained(full, pretrained, self.layers)
        for name in self.layers:
            self.add_module(name, getattr(full, name))

    def feature_size(self, image_size: int) -> int:
        size = conv_output_size(image_size, 3, 2)  # Conv2d_1a_3x3
        size = conv_output_size(size, 3)  # Conv2d_2a_3x3 (Conv2d_2b_3x3 keeps the size)
        size = conv_output_size(size, 3, 2)  # maxpool1 (Conv2d_3b_1x1 keeps the size)
        size = conv_output_size(size, 3)  # Conv2d_4a_3x3
        return conv_output_size(size, 3, 2)  # maxpool2; the Mixed_5 blocks keep the size

    def features(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        taps = {}
        for name in self.layers:
            x = getattr(self, name)(x)
            if name in self.tap_channels:
                taps[name] = x
        return taps


class ResNet18Backbone(Backbone):
    """torchvision ResNet-18 up to ``layer2``; taps ``stem`` (64 ch, stride 4), ``layer1`` (64,
    stride 4), ``layer2`` (128, stride 8). Inputs get the ImageNet mean/std normalisation.

    Args:
        pretrained: local file with a torchvision ``ResNet`` (resnet18) state dict, or None.

    Examples:
        >>> ResNet18Backbone().feature_size(224)
        28
    """

    layers = ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2")
    tap_channels = {"stem": 64, "layer1": 64, "layer2": 128}
    output_tap = "layer2"

    def __init__(self, pretrained: str | os.PathLike | None = None) -> None:
        super().__init__()
        full = torchvision.models.resnet18(weights=None)
        if pretrained is not None:
            _load_pretrained(full, pretrained, self.layers)
        self.stem = nn.Sequential(full.conv1, full.bn1, full.relu, full.maxpool)
        self.layer1 = full.layer1
        self.layer2 = full.layer2
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def normalize(self, images: torch.Tensor) -> torch.Tensor:
        return (images - self.mean) / self.std

    def feature_size(self, image_size: int) -> int:
        size = conv_output_size(image_size, 7, 2, 3)  # conv1
        size = conv_output_size(size, 3, 2, 1)  # maxpool (layer1 keeps the size)
        return conv_output_size(size, 3, 2, 1)  # layer2's first block

    def features(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        stem = self.stem(x)
        layer1 = self.layer1(stem)
        return {"stem": stem, "layer1": layer1, "layer2": self.layer2(layer1)}


class SmallBackbone(Backbone):
    """Compact conv stem trained from scratch: taps ``block1`` (32 ch, stride 2), ``block2`` (64,
    stride 4), ``block3`` (128, stride 8), ``block4`` (128, stride 8), each a 3x3 conv-BN-ReLU.

    About 260k parameters and 20 MMAC per 64 px image, so the whole net trains on two CPU cores.

    Args:
        pretrained: local file with a state dict of this module (e.g. from an earlier run), or None.

    Examples:
        >>> SmallBackbone().feature_size(96)
        12
    """

    tap_channels = {"block1": 32, "block2": 64, "block3": 128, "block4": 128}
    output_tap = "block4"
    strides = (2, 2, 2, 1)

    def __init__(self, pretrained: str | os.PathLike | None = None) -> None:
        super().__init__()
        in_channels = 3
        for (name, channels), stride in zip(self.tap_channels.items(), self.strides, strict=True):
            self.add_module(name, conv_bn_relu(in_channels, channels, stride))
            in_channels = channels
        if pretrained is not None:
            _load_pretrained(self, pretrained, tuple(self.tap_channels))

    def feature_size(self, image_size: int) -> int:
        size = image_size
        for stride in self.strides:
            size = conv_output_size(size, 3, stride, 1)
        return size

    def features(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        taps = {}
        for name in self.tap_channels:
            x = getattr(self, name)(x)
            taps[name] = x
        return taps


def build_backbone(name: str, pretrained: str | os.PathLike | None = None) -> Backbone:
    """The backbone called ``name`` (one of :data:`BACKBONES`), weights from ``pretrained``.

    Raises:
        ValueError: unknown name.
        FileNotFoundError: ``pretrained`` names a file that does not exist.
    """
    classes = {
        "small": SmallBackbone,
        "inception_v3": InceptionV3Backbone,
        "resnet18": ResNet18Backbone,
    }
    if name not in classes:
        raise ValueError(f"unknown backbone {name!r}; expected one of {list(BACKBONES)}")
    return classes[name](pretrained)
