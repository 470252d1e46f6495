"""AT-Net: a backbone, extra conv layers and multi-level spatial attention (paper Sec. II-A)."""

from __future__ import annotations

import operator
import os
from collections.abc import Sequence

import torch
from torch import nn

from atnet_rl.nets.attention import NORMALIZATIONS, SpatialAttention
from atnet_rl.nets.backbones import conv_bn_relu
from atnet_rl.nets.base import EmbeddingNet

DEFAULT_WIDTHS = {"inception_v3": 152, "resnet18": 168, "small": 128}
LEVELS = (1, 2, 3)


class ATNet(EmbeddingNet):
    """Attentive Task-Net: time-contrastive embedding with attention at three depths.

    The backbone's output tap feeds four 3x3 conv-BN-ReLU stages of width ``C``. The first three
    stages' outputs are the tapped maps L1, L2, L3; the fourth stage, global-average-pooled, is the
    global vector ``g`` (the last feature map before the output layer, reduced to a vector). For
    each level in ``levels`` a :class:`~atnet_rl.nets.attention.SpatialAttention` block attends
    over ``L_s`` with respect to ``g``; the attended vectors are concatenated (in level order) and
    one linear layer gives the embedding, with no normalisation or activation after it.
    ``extended=True`` adds a second 3x3 stride-1 conv-BN-ReLU to stages 2 and 3 (the taps are then
    the stage ends), the paper's "AT-Net (extended)".

    Layer table for Inception-v3 at 299 px (``C = 152``, trainable parameters, backbone frozen):

    ==============  ===========================================  ===========  =========
    layer           op                                           output       params
    ==============  ===========================================  ===========  =========
    backbone        Inception-v3 to ``Mixed_5d``, frozen          288 x 35²    (991,200)
    stage1 -> L1    3x3 conv s1 288->152, BN, ReLU                152 x 35²    394,288
    stage2 -> L2    3x3 conv s2 152->152, BN, ReLU                152 x 18²    208,240
    stage3 -> L3    3x3 conv s2 152->152, BN, ReLU                152 x 9²     208,240
    stage4 -> g     3x3 conv s2 152->152, BN, ReLU, global mean   152          208,240
    Att1..Att3      1x1 conv 152->152 (+bias), u: 1x1 152->1      1 x h x w    3 x 23,408
    fc              concat 3 x 152 -> embedding_dim 32            32           14,624
    total                                                                      1,103,856
    ==============  ===========================================  ===========  =========

    That is 1,103,856 trainable parameters (paper: 1082k); ``extended`` adds 2 x 208,240 for
    1,520,336 (paper: 1580k). ResNet-18 (to ``layer2``, 128 ch) uses ``C = 168``: 1,058,768
    (paper's Resnet ablation: 1080k). The ``small`` backbone uses ``C = 128``. Att12, Att23, Att13
    drop one attention block (and shrink ``fc``).

    Choices where the paper is silent: the taps are the extra conv stages (trainable, so the
    attention can shape them; the paper says the shallow layers are "incentivised" to learn task
    features), not frozen backbone layers; ``g`` is a global average pool; no dropout; batch norm
    with PyTorch's defaults; ``weight_decay`` is 1e-6 on conv/linear weights, the TCN head's value,
    since the paper trains both under one setup.

    Args:
        backbone: ``"small"``, ``"inception_v3"`` or ``"resnet18"``.
        levels: which of L1, L2, L3 are attended: (1, 2, 3) is Att123, (1, 2) Att12, and so on.
        normalization: ``"sigmoid"`` (paper) or ``"softmax"`` (ablation) attention weights.
        embedding_dim: width of the embedding.
        extended: two more conv layers (the "extended" ablation).
        image_size: side of the square input images the net takes.
        pretrained: local weights file for the backbone (see :mod:`atnet_rl.nets.backbones`).
        freeze_backbone: freeze the backbone; None (default) freezes it iff ``pretrained`` is
            given.
        width: channels ``C`` of the extra conv stages (and of ``g``); None picks the backbone's
            default above.

    Examples:
        >>> import torch
        >>> net = ATNet(backbone="small", levels=(1, 2, 3), image_size=64)
        >>> embeddings, maps = net(torch.rand(4, 3, 64, 64), return_attention=True)
        >>> tuple(embeddings.shape), {level: tuple(m.shape) for level, m in maps.items()}
        ((4, 32), {1: (4, 1, 8, 8), 2: (4, 1, 4, 4), 3: (4, 1, 2, 2)})
    """

    architecture = "ATNet"
    weight_decay = 1e-6

    def __init__(
        self,
        backbone: str = "small",
        levels: Sequence[int] = LEVELS,
        normalization: str = "sigmoid",
        embedding_dim: int = 32,
        extended: bool = False,
        image_size: int = 64,
        pretrained: str | os.PathLike | None = None,
        freeze_backbone: bool | None = None,
        width: int | None = None,
    ) -> None:
        expected = f"levels must be a non-empty subset of {LEVELS} without repeats, got {levels!r}"
        try:
            given = [operator.index(level) for level in levels]
        except TypeError:
            raise ValueError(expected) from None
        chosen = tuple(sorted(set(given)))
        if isinstance(levels, str) or not chosen or not set(chosen) <= set(LEVELS):
            raise ValueError(expected)
        if len(chosen) != len(given):
            raise ValueError(expected)
        if normalization not in NORMALIZATIONS:
            raise ValueError(
                f"normalization must be one of {list(NORMALIZATIONS)}, got {normalization!r}"
            )
        if width is None:
            width = DEFAULT_WIDTHS.get(backbone, 0)
        config = {
            "backbone": backbone, "levels": list(chosen), "normalization": normalization,
            "embedding_dim": embedding_dim, "extended": bool(extended), "image_size": image_size,
            "pretrained": pretrained, "width": int(width),
        }  # fmt: skip
        super().__init__(config, freeze_backbone)
        if width < 1:
            raise ValueError(f"width must be a positive int, got {width}")
        self.levels = chosen
        depth = 2 if extended else 1
        self.stages = nn.ModuleList(
            [
                conv_bn_relu(self.backbone.out_channels, width),
                self._stage(width, depth),
                self._stage(width, depth),
                conv_bn_relu(width, width, stride=2),
            ]
        )
        self.attention = nn.ModuleDict(
            {str(level): SpatialAttention(width, width, normalization) for level in chosen}
        )
        self.fc = nn.Linear(len(chosen) * width, embedding_dim)

    @staticmethod
    def _stage(width: int, depth: int) -> nn.Sequential:
        layers = [conv_bn_relu(width, width, stride=2)]
        layers += [conv_bn_relu(width, width) for _ in range(depth - 1)]
        return nn.Sequential(*layers)

    def head(self, taps: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[int, torch.Tensor]]:
        x = taps[self.backbone.output_tap]
        local = {}
        for level, stage in enumerate(self.stages[:3], start=1):
            x = stage(x)
            local[level] = x
        global_vector = self.stages[3](x).mean(dim=(2, 3))
        vectors, maps = [], {}
        for level in self.levels:
            vector, maps[level] = self.attention[str(level)](local[level], global_vector)
            vectors.append(vector)
        return self.fc(torch.cat(vectors, dim=1)), maps
