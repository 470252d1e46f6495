"""``ATNetEmbedding``: a TorchRL transform from uint8 frames to AT-Net / TCN embeddings."""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from atnet_rl.nets import EmbeddingNet, load_embedding_net


class ATNetEmbedding(Transform):
    """Embeds image observations with an AT-Net or TCN network.

    The TorchRL counterpart is :class:`~torchrl.envs.transforms.R3MTransform`: frames come in as
    the envs emit them (``uint8 [*batch, H, W, 3]``, any number of leading batch dimensions), are
    flattened into one batch, converted to ``float32`` in ``[0, 1]`` and channels-first, resized
    to ``model.image_size`` when they are not that size already, and run through the network in
    one forward pass; the embedding ``float32 [*batch, D]`` is written under ``out_keys``. The
    network owns its own normalisation (Inception wants ``[-1, 1]``), so none is applied here.
    Unlike R3MTransform this is one transform, not a :class:`~torchrl.envs.transforms.Compose`:
    the conversion is a few tensor ops fused around the forward, so the transform costs about
    what the bare network costs (``recipes/bench_transforms.py`` measures it).

    Resizing is bilinear with antialiasing (``torch.nn.functional.interpolate``); a frame that is
    not square is stretched to the square ``image_size``.

    Specs: the observation spec gets ``Unbounded(float32, [*batch, D])`` per out key on the
    device of the pixel spec; the pixel entries are removed unless ``keep_pixels=True``; with
    ``attention_keys`` each requested attention level gets ``Unbounded(float32, [*batch, 1, h,
    w])`` (h, w as the network produces them for an ``image_size`` input).

    Modes and gradients: with ``fine_tune=False`` (default) the network runs under
    :func:`torch.no_grad` and always in eval mode, whatever ``train()``/``eval()`` is called on
    the transform (a replay buffer never calls ``eval()``). With ``fine_tune=True`` gradients
    flow into the network and its mode follows the transform's: :class:`TransformedEnv` puts it in
    eval mode, call ``transform.train()`` for train-mode normalisation layers. A caller that
    wraps the transform in ``torch.no_grad()`` still gets no gradients.

    The transform runs at reset as well as at step, and :meth:`forward` embeds replay-buffer
    samples: it embeds ``in_keys`` at the root and under ``"next"``, wherever they are.

    Args:
        model_or_checkpoint (EmbeddingNet, str or Path): an :class:`atnet_rl.nets.ATNet` /
            :class:`atnet_rl.nets.TCN`, or the path of a checkpoint that
            :func:`atnet_rl.nets.load_embedding_net` reads.
        in_keys (sequence of NestedKey): the pixel entries to embed. Defaults to ``["pixels"]``.
        out_keys (sequence of NestedKey): one embedding entry per in key. Defaults to
            ``["atnet_embedding"]``.
        keep_pixels (bool): keep the pixel entries in the tensordict and the spec. Defaults to
            ``False``.
        attention_keys (mapping int -> NestedKey, optional): attention level -> output key, e.g.
            ``{1: "attention_1", 3: "attention_3"}``; the levels must be ones the network returns
            (ATNet: its ``levels``; TCN has none). Only with a single in key.
        fine_tune (bool): let gradients flow into the network (see above). Defaults to ``False``.
        device (torch.device or str, optional): where the network runs. ``None``: it follows the
            transform, and :class:`~torchrl.envs.TransformedEnv` moves it to the env's device.
            Given: the network stays there (``.to()`` calls leave it), frames are moved to it and
            embeddings back to the frames' device, so the specs keep the env's device; this is
            how one GPU encoder serves a CPU :class:`~torchrl.envs.ParallelEnv`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from atnet_rl.nets import ATNet
        >>> embed = ATNetEmbedding(ATNet(backbone="small", image_size=32))
        >>> frames = torch.zeros(4, 2, 48, 48, 3, dtype=torch.uint8)
        >>> embed(TensorDict(pixels=frames, batch_size=[4, 2]))["atnet_embedding"].shape
        torch.Size([4, 2, 32])
    """

    def __init__(
        self,
        model_or_checkpoint: EmbeddingNet | str | Path,
        in_keys: Sequence[NestedKey] = ("pixels",),
        out_keys: Sequence[NestedKey] = ("atnet_embedding",),
        keep_pixels: bool = False,
        attention_keys: Mapping[int, NestedKey] | None = None,
        fine_tune: bool = False,
        device: torch.device | str | None = None,
    ):
        if isinstance(model_or_checkpoint, str | Path):
            model = load_embedding_net(model_or_checkpoint)
        elif isinstance(model_or_checkpoint, EmbeddingNet):
            model = model_or_checkpoint
        else:
            raise TypeError(
                "model_or_checkpoint must be an atnet_rl.nets.EmbeddingNet (ATNet, TCN) or a "
                f"checkpoint path; got {type(model_or_checkpoint).__name__}"
            )
        in_keys, out_keys = list(in_keys), list(out_keys)
        if len(in_keys) != len(out_keys) or not in_keys:
            raise ValueError(
                f"in_keys and out_keys must be non-empty and of equal length; got in_keys={in_keys}"
                f", out_keys={out_keys}"
            )
        attention_keys = dict(attention_keys or {})
        if attention_keys and len(in_keys) != 1:
            raise ValueError(
                f"attention_keys needs exactly one in key (which image's maps?); got {in_keys}"
            )
        super().__init__(in_keys=in_keys, out_keys=[*out_keys, *attention_keys.values()])
        self.embedding_keys = self.out_keys[: len(in_keys)]
        self.attention_keys = dict(zip(attention_keys, self.out_keys[len(in_keys) :], strict=True))
        self.keep_pixels = keep_pixels
        self.fine_tune = fine_tune
        self._pinned_device = torch.device(device) if device is not None else None
        self.model = model if device is None else model.to(device)
        self.image_size = int(model.image_size)
        self.embedding_dim = int(model.embedding_dim)
        self.train(self.training)
        self._attention_shapes = self._measure_attention_shapes() if attention_keys else {}

    @property
    def device(self) -> torch.device | None:
        """The device the network is pinned to (the ``device`` argument), or ``None`` when it
        follows the transform."""
        return self._pinned_device

    def train(self, mode: bool = True) -> ATNetEmbedding:
        super().train(mode)
        if not self.fine_tune:
            self.model.eval()
        return self

    def to(self, *args, **kwargs) -> ATNetEmbedding:
        if self._pinned_device is None:
            return super().to(*args, **kwargs)
        # A pinned network ignores device moves (TransformedEnv moves every transform to the
        # env's device); embeddings are sent back to the frames' device instead.
        self.empty_cache()
        return self

    def _measure_attention_shapes(self) -> dict[int, torch.Size]:
        device = next(self.model.parameters()).device
        probe = torch.zeros(1, 3, self.image_size, self.image_size, device=device)
        was_training = self.model.training
        self.model.eval()
        with torch.no_grad():
            _, maps = self.model(probe, return_attention=True)
        self.model.train(was_training)
        missing = [level for level in self.attention_keys if level not in maps]
        if missing:
            raise ValueError(
                f"attention_keys asks for levels {missing}, but {type(self.model).__name__} "
                f"returns attention levels {sorted(maps)}"
            )
        return {level: maps[level].shape[1:] for level in self.attention_keys}

    def _preprocess(self, frames: torch.Tensor, key: NestedKey) -> torch.Tensor:
        return frames_to_images(frames, self.image_size, self._pinned_device,
                                f"{type(self).__name__}: entry {key!r}")

    def _embed(
        self, frames: torch.Tensor, key: NestedKey, with_attention: bool
    ) -> tuple[torch.Tensor, dict[int, torch.Tensor]]:
        batch = frames.shape[:-3]
        grad = contextlib.nullcontext() if self.fine_tune else torch.no_grad()
        with grad:
            images = self._preprocess(frames, key)
            if with_attention:
                embedding, maps = self.model(images, return_attention=True)
            else:
                embedding, maps = self.model(images), {}
        embedding = embedding.to(frames.device).reshape(*batch, self.embedding_dim)
        maps = {
            level: maps[level].to(frames.device).reshape(*batch, *maps[level].shape[1:])
            for level in self.attention_keys
            if with_attention
        }
        return embedding, maps

    def embed(self, frames: torch.Tensor) -> torch.Tensor:
        """Embeds uint8 frames ``[*batch, H, W, 3]`` -> ``float32 [*batch, D]`` as a step does."""
        return self._embed(frames, "frames", with_attention=False)[0]

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        with_attention = bool(self.attention_keys)
        for in_key, out_key in zip(self.in_keys, self.embedding_keys, strict=True):
            frames = next_tensordict.get(in_key, None)
            if frames is None:
                if self.missing_tolerance:
                    continue
                raise KeyError(
                    f"{type(self).__name__}: key {in_key!r} not found; keys present: "
                    f"{sorted(map(str, next_tensordict.keys(True, True)))}"
                )
            embedding, maps = self._embed(frames, in_key, with_attention)
            next_tensordict.set(out_key, embedding)
            for level, key in self.attention_keys.items():
                next_tensordict.set(key, maps[level])
        if not self.keep_pixels:
            next_tensordict.exclude(*self.in_keys, inplace=True)
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Embeds a replay-buffer sample: ``in_keys`` at the root and under ``"next"``."""
        return embed_sample(self, tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec = observation_spec.clone()
        present = list(observation_spec.keys(True, True))
        for in_key, out_key in zip(self.in_keys, self.embedding_keys, strict=True):
            if in_key not in present:
                raise KeyError(
                    f"{type(self).__name__}: key {in_key!r} is not in the observation spec; keys "
                    f"present: {sorted(map(str, present))}"
                )
            spec = observation_spec[in_key]
            if spec.dtype != torch.uint8 or len(spec.shape) < 3 or spec.shape[-1] != 3:
                raise ValueError(
                    f"{type(self).__name__}: spec of {in_key!r} must be uint8 [..., H, W, 3]; got "
                    f"dtype {spec.dtype}, shape {tuple(spec.shape)}"
                )
            batch = spec.shape[:-3]
            observation_spec[out_key] = Unbounded(
                shape=(*batch, self.embedding_dim), dtype=torch.float32, device=spec.device
            )
            for level, key in self.attention_keys.items():
                observation_spec[key] = Unbounded(
                    shape=(*batch, *self._attention_shapes[level]),
                    dtype=torch.float32,
                    device=spec.device,
                )
        if not self.keep_pixels:
            for in_key in self.in_keys:
                del observation_spec[in_key]
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(model={type(self.model).__name__}, in_keys={self.in_keys}, "
            f"out_keys={self.out_keys}, image_size={self.image_size}, "
            f"embedding_dim={self.embedding_dim}, fine_tune={self.fine_tune})"
        )


def frames_to_images(frames: torch.Tensor, image_size: int, device: torch.device | None,
                     what: str) -> torch.Tensor:
    """uint8 frames ``[*batch, H, W, 3]`` -> float ``[B, 3, image_size, image_size]`` in [0, 1]
    on ``device`` (``None``: where the frames are), as :class:`ATNetEmbedding` feeds its network;
    ``what`` names the entry in the error."""
    if frames.dtype != torch.uint8 or frames.ndim < 3 or frames.shape[-1] != 3:
        raise ValueError(
            f"{what} must be uint8 [..., H, W, 3]; got dtype {frames.dtype}, shape "
            f"{tuple(frames.shape)}"
        )
    images = frames.reshape(-1, *frames.shape[-3:]).permute(0, 3, 1, 2)
    if device is not None:
        images = images.to(device, non_blocking=True)
    # contiguous() first: the conversion then writes NCHW directly, which is what convs want.
    images = images.contiguous().float().mul_(1.0 / 255.0)
    if images.shape[-2:] != (image_size, image_size):
        images = F.interpolate(
            images,
            size=(image_size, image_size),
            mode="bilinear",
            align_corners=False,
            antialias=True,
        ).clamp_(0.0, 1.0)  # the filter's rounding lands a few values just above 1
    return images


def embed_sample(transform: Transform, tensordict: TensorDictBase) -> TensorDictBase:
    """Runs ``transform._call`` on a replay-buffer sample wherever its ``in_keys`` are: at the
    root and under ``"next"``."""
    found = False
    for sub in (tensordict, tensordict.get("next", None)):
        if not isinstance(sub, TensorDictBase):
            continue
        keys = sub.keys(True, True)
        if any(key in keys for key in transform.in_keys):
            transform._call(sub)
            found = True
    if not found:
        raise KeyError(
            f"{type(transform).__name__}: none of {transform.in_keys} found at the root or under "
            f"'next'; keys present: {sorted(map(str, tensordict.keys(True, True)))}"
        )
    return tensordict
