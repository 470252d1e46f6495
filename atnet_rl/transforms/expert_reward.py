"""``ExpertAlignmentReward``: reward = minus the distance to the expert video's embedding at t."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from atnet_rl.data.video_decode import CropMode, decode_video
from atnet_rl.transforms.embedding import ATNetEmbedding

# Frames embedded per forward pass when building an expert trajectory from a video.
_EMBED_CHUNK = 64


def embed_trajectory(frames: torch.Tensor | np.ndarray, embedding: ATNetEmbedding) -> torch.Tensor:
    """The expert trajectory ``[T, D]`` (CPU) of frames ``uint8 [T, H, W, 3]`` (RGB), embedded in
    chunks by the same preprocessing and network as the env's observations."""
    frames = torch.as_tensor(frames)
    if frames.dtype != torch.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(
            f"expert frames must be uint8 [T, H, W, 3]; got dtype {frames.dtype}, shape "
            f"{tuple(frames.shape)}"
        )
    if frames.shape[0] == 0:
        raise ValueError("expert frames are empty (T = 0)")
    with torch.no_grad():
        return torch.cat([embedding.embed(chunk) for chunk in frames.split(_EMBED_CHUNK)]).cpu()


def _declare_reward(reward_spec: Composite, key: NestedKey) -> Composite:
    """``reward_spec`` with ``key`` declared as ``Unbounded(float32, [*batch, 1])``."""
    reward_spec = reward_spec.clone()
    reward_spec[key] = Unbounded(
        shape=(*reward_spec.shape, 1), dtype=torch.float32, device=reward_spec.device
    )
    return reward_spec


def _next_of(tensordict: TensorDictBase, transform: Transform,
            reads: list[NestedKey]) -> TensorDictBase:
    """The ``"next"`` entry of a replay sample that ``transform`` relabels from ``reads``."""
    next_tensordict = tensordict.get("next", None)
    if not isinstance(next_tensordict, TensorDictBase):
        raise KeyError(
            f"{type(transform).__name__}: the sample has no 'next' entry (keys present: "
            f"{sorted(map(str, tensordict.keys()))}); relabelling reads "
            + " and ".join(f"('next', {key!r})" for key in reads)
        )
    return next_tensordict


class ExpertAlignmentReward(Transform):
    """Rewards the agent for looking like the expert video at the same time step.

    The reward of the paper (Section II-C), ``R_t = -scale * ||e_t - E[min(t, T-1)]||_2``, where
    ``E`` is the expert trajectory ``[T, D]`` (the embeddings of one expert video's frames) and
    ``e_t`` the embedding of the observation after the agent's ``t``-th action.

    Time index: ``t`` is the ``step_key`` entry of the step output, i.e. ``("next",
    "step_count")`` as :class:`~torchrl.envs.StepCounter` writes it: ``0`` after reset, ``t``
    after the ``t``-th action. So the first action's reward compares with expert frame ``1``
    (frame ``0`` of an expert video is its reset frame, frame ``k`` the one after its ``k``-th
    action). Once ``t >= T`` the target stays the last expert frame.

    Options:

    - ``window=w``: the distance is the smallest over the expert frames ``c-w .. c+w`` (clipped
      to ``[0, T-1]``) with ``c = min(t, T-1)``; it forgives an agent that is a few steps early
      or late. ``w=0`` is the plain rule.
    - ``normalize=True``: the distance is divided by the expert's own mean step distance
      ``mean_k ||E[k+1] - E[k]||`` (computed once), so ``-1`` means "one typical expert step
      away" whatever the embedding's scale.
    - ``weights=w``: every distance is taken in the weighted space ``x * w`` (``w`` a ``[D]``
      tensor), the expert's step distance too; it lets parts of a vector in other units (metres,
      radians, fractions) count alike.

    Any vector can stand in for the embedding (``in_key``): the agents of this library also pay
    for matching the expert's joint angles or its task state (``reward.source`` of the DDPG
    recipe), the ceilings that a perfect embedding could give.

    In a :class:`~torchrl.envs.TransformedEnv` the transforms run in order on each step output,
    so :class:`~torchrl.envs.StepCounter` and the embedding transform must come before this one.
    The reward is written at step only (there is none at reset); it replaces the env's
    ``out_key`` entry and the reward spec declares it as ``Unbounded(float32, [*batch, 1])``.

    The expert trajectory is a registered buffer (``.to(device)`` moves it, ``state_dict`` holds
    it) and never enters the tensordict, so nothing undeclared appears in a rollout and
    :func:`~torchrl.envs.utils.check_env_specs` passes.

    :meth:`forward` relabels replay-buffer samples: it reads ``("next", in_key)`` and
    ``("next", step_key)`` and writes ``("next", out_key)`` (the layout a collector produces).

    Args:
        expert (Tensor): the expert trajectory, ``[T, D]`` float.
        in_key (NestedKey): the embedding entry. Defaults to ``"atnet_embedding"``.
        step_key (NestedKey): the step counter entry. Defaults to ``"step_count"``.
        out_key (NestedKey): the reward entry. Defaults to ``"reward"``.
        scale (float): the reward multiplier. Defaults to ``1.0``.
        window (int): the time tolerance ``w`` in steps (see above). Defaults to ``0``.
        normalize (bool): divide by the expert's mean step distance. Defaults to ``False``.
        weights (Tensor, optional): ``[D]`` positive weights of the entries. Defaults to none
            (all 1).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> reward = ExpertAlignmentReward(torch.tensor([[0.0, 0.0], [3.0, 4.0]]))
        >>> step = TensorDict(atnet_embedding=torch.zeros(2), step_count=torch.tensor([1]))
        >>> reward(TensorDict(next=step))["next", "reward"]
        tensor([-5.])
    """

    def __init__(
        self,
        expert: torch.Tensor,
        in_key: NestedKey = "atnet_embedding",
        step_key: NestedKey = "step_count",
        out_key: NestedKey = "reward",
        scale: float = 1.0,
        window: int = 0,
        normalize: bool = False,
        weights: torch.Tensor | None = None,
    ):
        if not isinstance(expert, torch.Tensor) or expert.ndim != 2 or expert.shape[0] < 1:
            shape = tuple(expert.shape) if isinstance(expert, torch.Tensor) else type(expert)
            raise ValueError(f"expert must be a [T, D] tensor with T >= 1; got {shape}")
        if not expert.is_floating_point():
            raise ValueError(f"expert must be a floating-point tensor; got dtype {expert.dtype}")
        if not torch.isfinite(expert).all():
            raise ValueError("expert contains NaN or infinite values")
        if int(window) != window or window < 0:
            raise ValueError(f"window must be a non-negative integer; got {window}")
        super().__init__(in_keys=[in_key, step_key], out_keys=[out_key])
        self.in_key, self.step_key = self.in_keys
        self.out_key = self.out_keys[0]
        self.scale = float(scale)
        self.window = int(window)
        self.normalize = normalize
        if weights is not None:
            weights = torch.as_tensor(weights, dtype=torch.float32)
            if weights.shape != expert.shape[-1:] or not bool((weights > 0).all()):
                raise ValueError(
                    f"weights must be {expert.shape[-1]} positive numbers, one per entry of the "
                    f"expert trajectory; got {weights.tolist()}"
                )
            weights = weights.clone()
        self.register_buffer("weights", weights)
        expert = expert.detach().to(torch.float32).clone()
        self.register_buffer("expert", expert)
        if normalize:
            self.register_buffer("expert_step_distance", self._step_distance(expert))
        self.register_buffer(
            "_offsets", torch.arange(-self.window, self.window + 1), persistent=False
        )

    def _step_distance(self, expert: torch.Tensor) -> torch.Tensor:
        if expert.shape[0] < 2:
            raise ValueError("normalize=True needs an expert of at least 2 frames")
        step = self._weighted(expert[1:] - expert[:-1]).norm(dim=-1).mean()
        if step <= 0:
            raise ValueError("normalize=True: the expert's frames are all identical")
        return step

    @classmethod
    def from_frames(
        cls, frames: torch.Tensor | np.ndarray, embedding: ATNetEmbedding, **kwargs
    ) -> ExpertAlignmentReward:
        """Builds the reward from expert frames ``uint8 [T, H, W, 3]`` (RGB) and ``embedding``.

        The frames go through the same preprocessing and network as the env's observations
        (:func:`embed_trajectory`).
        """
        return cls(embed_trajectory(frames, embedding), **kwargs)

    @classmethod
    def from_video(
        cls,
        path: str | Path,
        embedding: ATNetEmbedding,
        *,
        fps: float | None = None,
        control_hz: float | None = None,
        crop: CropMode = "center",
        side_pad: int = 200,
        **kwargs,
    ) -> ExpertAlignmentReward:
        """Builds the reward from an expert video file, preprocessed as the dataset reader does.

        Frames are decoded one at a time and cropped (``crop``, the reader's centre square by
        default) and resized to ``embedding.image_size`` as they are read
        (:func:`atnet_rl.data.video_decode.decode_video`), so the network sees the pixels it was
        trained on and memory holds only the small frames, whatever the video's length and
        resolution. With ``control_hz`` (the env's actions per second) the video is resampled in
        time to it, so expert frame ``t`` is what the expert looked like ``t / control_hz``
        seconds in; without it every frame is one step. ``fps`` overrides the container's frame
        rate. The returned reward's ``video_timing`` says which source frames were used.

        Raises:
            FileNotFoundError: the file does not exist.
            ValueError: naming the file: unreadable or empty; frames smaller than the crop;
                ``fps`` not positive; resampling a video whose container reports no frame rate
                without ``fps``.
        """
        frames, timing = decode_video(
            path, embedding.image_size, crop, side_pad, fps=fps, target_fps=control_hz,
            allow_upscale=False,
        )
        reward = cls.from_frames(frames, embedding, **kwargs)
        reward.video_timing = timing
        return reward

    def score(self, embedding: torch.Tensor, step_count: torch.Tensor) -> torch.Tensor:
        """The reward ``[*B, 1]`` of embeddings ``[*B, D]`` at step counts ``[*B, 1]`` (or
        ``[*B]``), outside any tensordict."""
        steps, width = self.expert.shape
        if embedding.shape[-1] != width:
            raise ValueError(
                f"{type(self).__name__}: embedding {self.in_key!r} has width "
                f"{embedding.shape[-1]}, the expert trajectory has width {width}"
            )
        expert = self.expert.to(embedding.device)
        t = step_count.reshape(embedding.shape[:-1]).to(expert.device).long().clamp(0, steps - 1)
        index = (t.unsqueeze(-1) + self._offsets.to(expert.device)).clamp(0, steps - 1)
        difference = self._weighted(embedding.unsqueeze(-2).float() - expert[index])
        distance = difference.norm(dim=-1).amin(-1)
        if self.normalize:
            distance = distance / self.expert_step_distance.to(distance.device)
        return (-self.scale * distance).unsqueeze(-1)

    def _weighted(self, difference: torch.Tensor) -> torch.Tensor:
        if self.weights is None:
            return difference
        return difference * self.weights.to(difference.device)

    def _get(self, tensordict: TensorDictBase, key: NestedKey, where: str) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is not None:
            return value
        present = sorted(map(str, tensordict.keys(True, True)))
        if key == self.step_key:
            raise KeyError(
                f"{type(self).__name__}: step counter {where}{key!r} not found (keys present: "
                f"{present}); add torchrl.envs.StepCounter() before this transform"
            )
        raise KeyError(
            f"{type(self).__name__}: embedding {where}{key!r} not found (keys present: {present}); "
            "put the embedding transform (ATNetEmbedding) before this transform"
        )

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        embedding = self._get(next_tensordict, self.in_key, "")
        step_count = self._get(next_tensordict, self.step_key, "")
        return next_tensordict.set(self.out_key, self.score(embedding, step_count))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabels a replay sample from ``("next", in_key)`` and ``("next", step_key)``."""
        next_tensordict = _next_of(tensordict, self, [self.in_key, self.step_key])
        embedding = self._get(next_tensordict, self.in_key, "'next', ")
        step_count = self._get(next_tensordict, self.step_key, "'next', ")
        next_tensordict.set(self.out_key, self.score(embedding, step_count))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        present = list(observation_spec.keys(True, True))
        if self.in_key not in present:
            raise KeyError(
                f"{type(self).__name__}: embedding {self.in_key!r} is not in the observation spec "
                f"(keys present: {sorted(map(str, present))}); put the embedding transform "
                "(ATNetEmbedding) before this transform"
            )
        if self.step_key not in present:
            raise KeyError(
                f"{type(self).__name__}: step counter {self.step_key!r} is not in the observation "
                f"spec (keys present: {sorted(map(str, present))}); add torchrl.envs.StepCounter() "
                "before this transform"
            )
        width = observation_spec[self.in_key].shape[-1]
        if width != self.expert.shape[-1]:
            raise ValueError(
                f"{type(self).__name__}: embedding {self.in_key!r} has width {width} in the spec, "
                f"the expert trajectory has width {self.expert.shape[-1]}"
            )
        return observation_spec

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        return _declare_reward(reward_spec, self.out_key)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(expert_frames={self.expert.shape[0]}, "
            f"width={self.expert.shape[1]}, in_key={self.in_key!r}, step_key={self.step_key!r}, "
            f"out_key={self.out_key!r}, scale={self.scale}, window={self.window}, "
            f"normalize={self.normalize})"
        )


class WorstCaseReward(Transform):
    """The most pessimistic of several expert-alignment rewards: ``R_t = min_k R^k_t``.

    An agent trained on one learned embedding's reward finds poses that the embedding maps next
    to the expert's frames without doing the task (reward hacking). Embeddings trained on other
    data are fooled by other poses, so the worst case of several is paid only for what fools all
    of them at once: the worst-case optimisation of reward-model ensembles (Coste et al. 2023,
    "Reward Model Ensembles Help Mitigate Overoptimization"). Each member keeps its own embedding
    entry, expert trajectory and rule; with ``normalize=True`` every member is in units of its
    own expert step, so the members' rewards compare whatever their embeddings' scales.

    In a :class:`~torchrl.envs.TransformedEnv` it stands where one
    :class:`ExpertAlignmentReward` would, after the step counter and every member's embedding
    transform; the reward is written at step only, into ``out_key`` (the members' own
    ``out_key`` is not used). :meth:`forward` relabels replay-buffer samples as the members do.

    Args:
        members (sequence of ExpertAlignmentReward): at least two, with distinct ``in_key``
            and one ``step_key``.
        out_key (NestedKey): the reward entry. Defaults to ``"reward"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> a = ExpertAlignmentReward(torch.tensor([[0.0], [1.0]]), in_key="a")
        >>> b = ExpertAlignmentReward(torch.tensor([[0.0], [3.0]]), in_key="b")
        >>> step = TensorDict(a=torch.zeros(1), b=torch.zeros(1), step_count=torch.tensor([1]))
        >>> WorstCaseReward([a, b])(TensorDict(next=step))["next", "reward"]
        tensor([-3.])
    """

    def __init__(self, members: list[ExpertAlignmentReward], out_key: NestedKey = "reward"):
        members = list(members)
        if len(members) < 2 or not all(isinstance(m, ExpertAlignmentReward) for m in members):
            raise ValueError("WorstCaseReward needs at least two ExpertAlignmentReward members; "
                             f"got {[type(m).__name__ for m in members]}")
        embedding_keys = [m.in_key for m in members]
        if len(set(embedding_keys)) != len(embedding_keys):
            raise ValueError(f"the members must read distinct embedding entries; got "
                             f"{embedding_keys}")
        step_keys = {m.step_key for m in members}
        if len(step_keys) != 1:
            raise ValueError(f"the members must read one step counter; got {sorted(step_keys)}")
        super().__init__(in_keys=[*embedding_keys, members[0].step_key], out_keys=[out_key])
        self.members = torch.nn.ModuleList(members)
        self.out_key = self.out_keys[0]

    def _worst(self, next_tensordict: TensorDictBase, where: str) -> torch.Tensor:
        rewards = [m.score(m._get(next_tensordict, m.in_key, where),
                           m._get(next_tensordict, m.step_key, where)) for m in self.members]
        return torch.stack(rewards).amin(0)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict.set(self.out_key, self._worst(next_tensordict, ""))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabels a replay sample from each member's ``("next", in_key)`` and the step."""
        next_tensordict = _next_of(tensordict, self, self.in_keys)
        next_tensordict.set(self.out_key, self._worst(next_tensordict, "'next', "))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for member in self.members:
            member.transform_observation_spec(observation_spec)
        return observation_spec

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        return _declare_reward(reward_spec, self.out_key)

    def __repr__(self) -> str:
        keys = [m.in_key for m in self.members]
        return f"{type(self).__name__}(members={keys}, out_key={self.out_key!r})"
