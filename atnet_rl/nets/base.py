"""``EmbeddingNet``: what AT-Net and the TCN baseline share.

An embedding net maps images ``[B, 3, H, W]`` in [0, 1] to embeddings ``[B, D]``. It owns its
input normalisation (through its backbone), checks its input, knows how to rebuild itself from
a checkpoint, and keeps a frozen backbone in eval mode.

Checkpoint format (see :mod:`atnet_rl.nets.checkpoint`): ``{"architecture": "ATNet" | "TCN",
"config": <the constructor's keyword arguments, JSON-able>, "state_dict": {name: tensor}}``. The
``pretrained`` weights file is recorded in the config but never read on reload: the state dict
already holds those weights, so a checkpoint loads on a machine that lacks the file.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from typing import Any, ClassVar, Self

import torch
from torch import nn

from atnet_rl.files import torch_save
from atnet_rl.nets.backbones import Backbone, build_backbone
from atnet_rl.nets.checkpoint import read_checkpoint


def resolve_freeze(freeze_backbone: bool | None, pretrained: str | os.PathLike | None) -> bool:
    """``freeze_backbone`` as given, or for None: frozen iff pretrained weights are loaded.

    A pretrained backbone stays fixed as in the paper and the TCN reference; a randomly
    initialised one (``pretrained=None``) is trained with the head, since frozen random features
    would carry nothing about the task.
    """
    if freeze_backbone is None:
        return pretrained is not None
    return bool(freeze_backbone)


class EmbeddingNet(nn.Module):
    """Base of :class:`~atnet_rl.nets.ATNet` and :class:`~atnet_rl.nets.TCN`.

    Subclasses call ``super().__init__(config, freeze_backbone)`` with ``config`` the JSON-able
    dict of their constructor's arguments (it must hold ``backbone``, ``image_size``,
    ``embedding_dim`` and ``pretrained``; the backbone is built here), build their head on
    ``self.backbone``, and implement :meth:`head`. Attributes: ``config`` (a copy on each
    read), ``image_size``, ``embedding_dim``, ``backbone``, ``backbone_frozen``,
    ``weight_decay`` (the L2 factor :meth:`param_groups` puts on conv and linear weights of the
    trainable part).

    Mode: when the backbone is frozen its parameters do not require grad and :meth:`train` keeps
    it in eval mode, so its batch-norm statistics stay those of the pretrained weights even while
    the head trains (the TCN reference runs the frozen Inception with ``is_training=False``).
    """

    architecture: ClassVar[str]
    weight_decay: ClassVar[float]

    def __init__(self, config: Mapping[str, Any], freeze_backbone: bool | None) -> None:
        super().__init__()
        image_size = int(config["image_size"])
        embedding_dim = int(config["embedding_dim"])
        if embedding_dim < 1:
            raise ValueError(f"embedding_dim must be a positive int, got {config['embedding_dim']}")
        pretrained = config.get("pretrained")
        self.backbone: Backbone = build_backbone(config["backbone"], pretrained)
        if self.backbone.feature_size(image_size) < 1:
            raise ValueError(
                f"image_size {image_size} is too small for backbone {config['backbone']!r}: its "
                "output feature map would be empty"
            )
        self.image_size = image_size
        self.embedding_dim = embedding_dim
        self.backbone_frozen = resolve_freeze(freeze_backbone, pretrained)
        self._config = {
            **config,
            "pretrained": None if pretrained is None else str(pretrained),
            "freeze_backbone": self.backbone_frozen,
        }
        if self.backbone_frozen:
            self.backbone.requires_grad_(False)
            self.backbone.eval()

    @property
    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the net: ``type(net)(**net.config)``."""
        return copy.deepcopy(self._config)

    def train(self, mode: bool = True) -> Self:
        """Set train/eval mode; a frozen backbone stays in eval mode either way."""
        super().train(mode)
        if self.backbone_frozen:
            self.backbone.eval()
        return self

    def head(self, taps: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[int, torch.Tensor]]:
        """Backbone taps -> (embeddings [B, D], attention maps {level: [B, 1, h, w]})."""
        raise NotImplementedError

    def check_images(self, images: Any) -> None:
        """Raise ValueError unless ``images`` is float [B, 3, S, S] in [0, 1], S = image_size."""
        name = type(self).__name__
        size = self.image_size
        expected = f"float images [B, 3, {size}, {size}] in [0, 1]"
        if not isinstance(images, torch.Tensor):
            raise ValueError(f"{name} expects {expected}, got a {type(images).__name__}")
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"{name} expects {expected}, got shape {tuple(images.shape)}")
        if tuple(images.shape[2:]) != (size, size):
            raise ValueError(
                f"{name} was built for {size}x{size} images ({expected}), got shape "
                f"{tuple(images.shape)}; resize the frames to image_size"
            )
        if not images.is_floating_point():
            raise ValueError(
                f"{name} expects {expected}, got dtype {images.dtype} "
                "(uint8 frames: use atnet_rl.data.frames_to_tensor)"
            )
        if images.shape[0] == 0:
            raise ValueError(f"{name} expects {expected} with B >= 1, got an empty batch")
        low, high = torch.aminmax(images)  # NaN propagates into both
        if not (low >= 0 and high <= 1):
            bad = images[~((images >= 0) & (images <= 1))]
            raise ValueError(
                f"{name} expects {expected}; {bad.numel()} values are outside [0, 1] "
                f"(min {images.nan_to_num(nan=0.0).min().item():.4g}, "
                f"max {images.nan_to_num(nan=0.0).max().item():.4g}, "
                f"NaN {int(bad.isnan().sum())})"
            )

    def forward(
        self, images: torch.Tensor, return_attention: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, dict[int, torch.Tensor]]:
        """Images [B, 3, S, S] in [0, 1] -> embeddings [B, D] (and attention maps if asked).

        Args:
            images: float tensor, S = ``image_size``; cast to the parameters' dtype.
            return_attention: also return ``{level: [B, 1, h, w]}`` (empty for TCN).
        """
        self.check_images(images)
        dtype = next(self.parameters()).dtype
        embeddings, maps = self.head(self.backbone(images.to(dtype)))
        return (embeddings, maps) if return_attention else embeddings

    def param_groups(self) -> list[dict[str, Any]]:
        """Trainable parameters as optimizer groups: conv/linear weights with ``weight_decay``,
        the rest (biases, batch-norm shifts, temperatures) without, as TF-slim's
        ``weights_regularizer`` does in the TCN reference. Frozen parameters are left out.

        Examples:
            >>> from atnet_rl.nets import TCN
            >>> net = TCN(backbone="small", image_size=64)
            >>> optimizer = torch.optim.Adam(net.param_groups(), lr=1e-4)
        """
        decayed, plain = [], []
        for module in self.modules():
            for name, parameter in module.named_parameters(recurse=False):
                if not parameter.requires_grad:
                    continue
                is_weight = name == "weight" and isinstance(module, nn.Conv2d | nn.Linear)
                (decayed if is_weight else plain).append(parameter)
        return [
            {"params": decayed, "weight_decay": self.weight_decay},
            {"params": plain, "weight_decay": 0.0},
        ]

    def num_trainable_parameters(self) -> int:
        """Number of scalars that require grad (the paper's parameter counts: head only)."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def checkpoint(self) -> dict[str, Any]:
        """``{"architecture", "config", "state_dict"}``; add keys (optimizer, step) and write it
        with :func:`atnet_rl.files.torch_save`."""
        state = {key: value.detach().cpu() for key, value in self.state_dict().items()}
        return {"architecture": self.architecture, "config": self.config, "state_dict": state}

    def save(self, path: str | os.PathLike) -> None:
        """Write :meth:`checkpoint` to ``path`` atomically (temp file + rename)."""
        torch_save(self.checkpoint(), path)

    @classmethod
    def from_checkpoint(cls, source: str | os.PathLike | Mapping[str, Any]) -> Self:
        """Rebuild a net from a checkpoint file (or loaded dict) written by :meth:`save`.

        The net comes back on the CPU in train mode; extra checkpoint keys are ignored; the
        ``pretrained`` file is not read (the state dict holds the weights).

        Raises:
            ValueError: the checkpoint holds another architecture, or its config or state dict
                does not fit this class.
        """
        checkpoint = read_checkpoint(source)
        where = source if not isinstance(source, Mapping) else "checkpoint dict"
        if checkpoint["architecture"] != cls.architecture:
            raise ValueError(
                f"{where} holds a {checkpoint['architecture']} checkpoint, not {cls.architecture}"
                f"; load it with {checkpoint['architecture']}.from_checkpoint or "
                "atnet_rl.nets.load_embedding_net"
            )
        config = dict(checkpoint["config"])
        pretrained = config.pop("pretrained", None)
        try:
            net = cls(**config, pretrained=None)
        except TypeError as error:
            raise ValueError(
                f"{where}: config {config} does not fit {cls.__name__}: {error}"
            ) from None
        try:
            net.load_state_dict(checkpoint["state_dict"])
        except RuntimeError as error:
            raise ValueError(f"{where}: state dict does not fit {cls.__name__}: {error}") from None
        net._config["pretrained"] = pretrained
        return net
