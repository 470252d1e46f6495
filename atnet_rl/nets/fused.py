"""``FusedATNets``: several AT-Nets of one architecture run as one network, for inference.

The reward ensemble of the DDPG recipe embeds every frame with three AT-Nets (the state's and
two reward members) that differ only in their weights. Run one after the other at batch size 1,
each spends most of its time in small convolutions that the CPU runs below its speed, plus the
per-operation overhead of some sixty tensor ops. Fused, the K nets are one chain of convolutions:

- the first convolution reads the shared input once, with the K nets' filters side by side
  (``K * C`` output channels);
- every later convolution is one grouped convolution (``groups=K``): group ``k`` is net ``k``'s
  layer, so nothing mixes between the nets;
- each batch norm (eval mode: a fixed affine map per channel) is folded into the convolution
  before it, ``w' = w * gamma / sqrt(var + eps)``, ``b' = beta - mean * gamma / sqrt(var + eps)``;
- the attention blocks' 1x1 convolutions are grouped the same way, and the final linear layers
  are one batched matrix product.

The result equals the K separate forwards up to float rounding (the folded batch norm and the
grouped kernels sum in another order). Only for inference: the weights are copied and folded
when the module is built (a later change to the nets does not reach it) and nothing here trains.

Examples:
    >>> import torch
    >>> from atnet_rl.nets import ATNet
    >>> nets = [ATNet(backbone="small", image_size=32).eval() for _ in range(3)]
    >>> fused = FusedATNets(nets)
    >>> images = torch.rand(2, 3, 32, 32)
    >>> tuple(fused(images).shape)
    (2, 3, 32)
    >>> torch.testing.assert_close(fused(images)[:, 1], nets[1](images))
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from atnet_rl.nets.atnet import ATNet
from atnet_rl.nets.backbones import SmallBackbone


def fusable(nets: Sequence[nn.Module]) -> bool:
    """Whether :class:`FusedATNets` can run ``nets``: at least two :class:`ATNet` of the small
    backbone (the shipped embeddings' architecture) with one config."""
    nets = list(nets)
    if len(nets) < 2 or not all(isinstance(net, ATNet) for net in nets):
        return False
    config = nets[0].config
    return isinstance(nets[0].backbone, SmallBackbone) and all(
        net.config == config for net in nets)


def _conv_bn_pairs(module: nn.Module) -> list[tuple[nn.Conv2d, nn.BatchNorm2d]]:
    """The (convolution, batch norm) pairs of a chain of ``conv_bn_relu`` blocks, in order."""
    layers = [m for m in module.modules() if isinstance(m, nn.Conv2d | nn.BatchNorm2d)]
    pairs = list(zip(layers[::2], layers[1::2], strict=True))
    if not all(isinstance(c, nn.Conv2d) and isinstance(b, nn.BatchNorm2d) for c, b in pairs):
        raise ValueError(f"{type(module).__name__} is not a chain of conv-BN-ReLU blocks")
    return pairs


def _folded(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """The weight and bias of ``conv`` followed by ``bn`` in eval mode, as one convolution."""
    factor = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    bias = bn.bias - bn.running_mean * factor
    return conv.weight * factor[:, None, None, None], bias


class _GroupedConv(nn.Module):
    """One conv-BN-ReLU layer of K nets (batch norm folded): ``shared`` when all K read one
    input (the K filter banks side by side), else grouped (net ``k`` reads group ``k``)."""

    def __init__(self, layers: Sequence[tuple[nn.Conv2d, nn.BatchNorm2d]], shared: bool):
        super().__init__()
        first = layers[0][0]
        weights, biases = zip(*(_folded(conv, bn) for conv, bn in layers), strict=True)
        self.register_buffer("weight", torch.cat(weights).detach().clone())
        self.register_buffer("bias", torch.cat(biases).detach().clone())
        self.stride, self.padding = first.stride, first.padding
        self.groups = 1 if shared else len(layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv2d(x, self.weight, self.bias, self.stride, self.padding,
                        groups=self.groups).relu_()


class FusedATNets(nn.Module):
    """K :class:`ATNet` (:func:`fusable`) as one module: images ``[B, 3, S, S]`` in ``[0, 1]``
    -> embeddings ``[B, K, D]``, ``[:, k]`` net ``k``'s (see the module docstring).

    Args:
        nets (sequence of ATNet): the nets, in the order of the output's second dimension; their
            batch norms are read as in eval mode, whatever mode they are in.
    """

    def __init__(self, nets: Sequence[ATNet]):
        super().__init__()
        nets = list(nets)
        if not fusable(nets):
            raise ValueError(
                "FusedATNets needs at least two ATNets of the small backbone with one config; "
                f"got {[type(net).__name__ for net in nets]}")
        first = nets[0]
        self.num_nets = len(nets)
        self.image_size, self.embedding_dim = first.image_size, first.embedding_dim
        self.width = first.config["width"]
        self.levels = first.levels
        self.normalization = first.attention[str(self.levels[0])].normalization
        with torch.no_grad():
            chains = [_conv_bn_pairs(net.backbone) + _conv_bn_pairs(net.stages) for net in nets]
            self.convs = nn.ModuleList(
                _GroupedConv(layers, shared=depth == 0)
                for depth, layers in enumerate(zip(*chains, strict=True)))
            # where the chain's taps end: stages 1-3 (the attended maps) and stage 4 (the global
            # vector's)
            backbone_depth = len(_conv_bn_pairs(first.backbone))
            stage_depths = [len(_conv_bn_pairs(stage)) for stage in first.stages]
            self.tap_ends = [backbone_depth + sum(stage_depths[: s + 1]) for s in range(4)]
            for level in self.levels:
                blocks = [net.attention[str(level)] for net in nets]
                self.register_buffer(f"project_weight_{level}", torch.cat(
                    [b.project.weight for b in blocks]).detach().clone())
                self.register_buffer(f"project_bias_{level}", torch.cat(
                    [b.project.bias for b in blocks]).detach().clone())
                self.register_buffer(f"score_weight_{level}", torch.cat(
                    [b.score.weight for b in blocks]).detach().clone())
            # fc: [K, D, F] and [K, 1, D] for one batched product over the nets
            self.register_buffer("fc_weight", torch.stack(
                [net.fc.weight.t() for net in nets]).detach().clone())
            self.register_buffer("fc_bias", torch.stack(
                [net.fc.bias[None] for net in nets]).detach().clone())

    def _attend(self, local: torch.Tensor, global_vector: torch.Tensor,
                level: int) -> torch.Tensor:
        k, width = self.num_nets, self.width
        projected = F.conv2d(local, getattr(self, f"project_weight_{level}"),
                             getattr(self, f"project_bias_{level}"), groups=k)
        scores = F.conv2d(projected + global_vector[:, :, None, None],
                          getattr(self, f"score_weight_{level}"), groups=k)
        batch, _, height, breadth = projected.shape
        projected = projected.view(batch, k, width, height, breadth)
        if self.normalization == "sigmoid":
            return (torch.sigmoid(scores)[:, :, None] * projected).mean(dim=(3, 4))
        attention = torch.softmax(scores.flatten(2), dim=-1).view_as(scores)
        return (attention[:, :, None] * projected).sum(dim=(3, 4))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images * 2.0 - 1.0  # the small backbone's normalisation (Backbone.normalize)
        taps = []
        for depth, conv in enumerate(self.convs, start=1):
            x = conv(x)
            if depth in self.tap_ends:
                taps.append(x)
        global_vector = taps[3].mean(dim=(2, 3))
        vectors = torch.cat([self._attend(taps[level - 1], global_vector, level)
                             for level in self.levels], dim=-1)  # [B, K, levels * width]
        return torch.baddbmm(self.fc_bias, vectors.transpose(0, 1), self.fc_weight).transpose(0, 1)
