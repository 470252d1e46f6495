"""``FusedEmbedding``: one frame entry embedded by several AT-Nets in one forward pass."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from atnet_rl.nets import ATNet
from atnet_rl.nets.fused import FusedATNets
from atnet_rl.transforms.embedding import embed_sample, frames_to_images


class FusedEmbedding(Transform):
    """What one :class:`~atnet_rl.transforms.ATNetEmbedding` per net would write, from one
    preprocessing of the frames and one forward of :class:`~atnet_rl.nets.fused.FusedATNets`.

    The DDPG recipe's reward ensemble embeds the policy camera's frames with three nets of one
    architecture; a transform per net converts the frames three times and runs three networks
    one after the other. Here net ``k``'s embedding goes to ``out_keys[k]``, equal to its own
    transform's up to float rounding. Frames, specs, devices and ``keep_pixels`` are as in
    ``ATNetEmbedding`` (one in key, no attention maps, no fine-tuning: the fused weights are a
    copy made here, so the nets must not change afterwards).

    Args:
        nets (sequence of ATNet): the nets (:func:`~atnet_rl.nets.fused.fusable`).
        in_key (NestedKey): the pixel entry. Defaults to ``"pixels"``.
        out_keys (sequence of NestedKey): one embedding entry per net.
        keep_pixels (bool): keep the pixel entry. Defaults to ``False``.
        device (torch.device or str, optional): where the fused network runs; ``None``: it
            follows the transform (see ``ATNetEmbedding``'s ``device``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from atnet_rl.nets import ATNet
        >>> nets = [ATNet(backbone="small", image_size=32).eval() for _ in range(2)]
        >>> embed = FusedEmbedding(nets, out_keys=["a", "b"])
        >>> frames = torch.zeros(4, 32, 32, 3, dtype=torch.uint8)
        >>> embed(TensorDict(pixels=frames, batch_size=[4]))["b"].shape
        torch.Size([4, 32])
    """

    def __init__(
        self,
        nets: Sequence[ATNet],
        in_key: NestedKey = "pixels",
        out_keys: Sequence[NestedKey] = (),
        keep_pixels: bool = False,
        device: torch.device | str | None = None,
    ):
        nets, out_keys = list(nets), list(out_keys)
        if len(out_keys) != len(nets):
            raise ValueError(f"FusedEmbedding needs one out key per net; got {len(nets)} nets "
                             f"and out_keys={out_keys}")
        super().__init__(in_keys=[in_key], out_keys=out_keys)
        self.keep_pixels = keep_pixels
        self._pinned_device = torch.device(device) if device is not None else None
        model = FusedATNets(nets).to(memory_format=torch.channels_last)
        self.model = model if device is None else model.to(device)
        self.image_size = model.image_size
        self.embedding_dim = model.embedding_dim

    @property
    def device(self) -> torch.device | None:
        """The device the network is pinned to, or ``None`` when it follows the transform."""
        return self._pinned_device

    def to(self, *args, **kwargs) -> FusedEmbedding:
        if self._pinned_device is None:
            return super().to(*args, **kwargs)
        self.empty_cache()  # pinned: the network stays (as ATNetEmbedding's does)
        return self

    def embed(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 frames ``[*batch, H, W, 3]`` -> ``float32 [*batch, K, D]``, net ``k``'s at
        ``[..., k, :]``."""
        batch = frames.shape[:-3]
        with torch.no_grad():
            images = frames_to_images(frames, self.image_size, self._pinned_device,
                                      f"{type(self).__name__}: entry {self.in_keys[0]!r}")
            # channels-last: the grouped convolutions' fastest layout on a CPU at batch 1 to 10
            embeddings = self.model(images.contiguous(memory_format=torch.channels_last))
        return embeddings.to(frames.device).reshape(*batch, len(self.out_keys),
                                                    self.embedding_dim)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        in_key = self.in_keys[0]
        frames = next_tensordict.get(in_key, None)
        if frames is None:
            if self.missing_tolerance:
                return next_tensordict
            raise KeyError(
                f"{type(self).__name__}: key {in_key!r} not found; keys present: "
                f"{sorted(map(str, next_tensordict.keys(True, True)))}"
            )
        embeddings = self.embed(frames)
        for k, out_key in enumerate(self.out_keys):
            next_tensordict.set(out_key, embeddings[..., k, :])
        if not self.keep_pixels:
            next_tensordict.exclude(in_key, inplace=True)
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Embeds a replay-buffer sample: the in key at the root and under ``"next"``."""
        return embed_sample(self, tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec = observation_spec.clone()
        in_key = self.in_keys[0]
        if in_key not in list(observation_spec.keys(True, True)):
            raise KeyError(f"{type(self).__name__}: key {in_key!r} is not in the observation "
                           "spec")
        spec = observation_spec[in_key]
        if spec.dtype != torch.uint8 or len(spec.shape) < 3 or spec.shape[-1] != 3:
            raise ValueError(
                f"{type(self).__name__}: spec of {in_key!r} must be uint8 [..., H, W, 3]; got "
                f"dtype {spec.dtype}, shape {tuple(spec.shape)}"
            )
        for out_key in self.out_keys:
            observation_spec[out_key] = Unbounded(
                shape=(*spec.shape[:-3], self.embedding_dim), dtype=torch.float32,
                device=spec.device)
        if not self.keep_pixels:
            del observation_spec[in_key]
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(nets={self.model.num_nets}, in_keys={self.in_keys}, "
                f"out_keys={self.out_keys}, image_size={self.image_size})")
