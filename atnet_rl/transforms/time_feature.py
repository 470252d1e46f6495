"""``TimeFeature``: the step counter as a float feature ``t / max_steps`` for the agent's state."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform


class TimeFeature(Transform):
    """Writes ``tau = min(step_count / max_steps, 1)`` (float32 ``[*batch, 1]``) at reset and step.

    Why: :class:`~atnet_rl.transforms.ExpertAlignmentReward` pays the agent for matching expert
    frame ``t``, so the reward depends on ``t``; without ``t`` in the state the same observation
    earns different rewards at different times and the MDP is not Markov. Pardo et al. (2018,
    "Time Limits in Reinforcement Learning") show that an agent in fixed-length episodes needs the
    remaining time in its input; ``t / max_steps`` is their time feature. Put it in the state
    with :class:`~torchrl.envs.CatTensors`.

    It reads ``step_key`` as :class:`~torchrl.envs.StepCounter` writes it (int64 ``[*batch, 1]``,
    ``0`` after reset), so StepCounter must come before this transform. Past ``max_steps`` (an env
    that does not truncate there) the feature stays at ``1``, which keeps it inside its
    ``Bounded(-1, 1)`` spec.

    ``frequencies=K`` appends ``sin(pi k tau), cos(pi k tau)`` for ``k = 1..K`` (width ``1 + 2K``):
    a time-indexed target such as the expert's trajectory changes sharply with ``tau`` (approach,
    tilt, hold), and an MLP fits a sharp function of one scalar input slowly; a Fourier encoding
    of it is the usual remedy (Tancik et al. 2020; DeepMimic's phase variable).

    Args:
        max_steps (int): the episode length ``T`` (StepCounter's ``max_steps``), >= 1.
        step_key (NestedKey): the step counter entry. Defaults to ``"step_count"``.
        out_key (NestedKey): the feature entry. Defaults to ``"time_feature"``.
        frequencies (int): number of sin/cos pairs after ``tau``. Defaults to ``0``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> feature = TimeFeature(max_steps=80)
        >>> feature._call(TensorDict(step_count=torch.tensor([20])))["time_feature"]
        tensor([0.2500])
        >>> TimeFeature(max_steps=80, frequencies=1)._call(
        ...     TensorDict(step_count=torch.tensor([40])))["time_feature"]
        tensor([ 5.0000e-01,  1.0000e+00, -4.3711e-08])
    """

    def __init__(
        self,
        max_steps: int,
        step_key: NestedKey = "step_count",
        out_key: NestedKey = "time_feature",
        frequencies: int = 0,
    ) -> None:
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
        if isinstance(frequencies, bool) or not isinstance(frequencies, int) or frequencies < 0:
            raise ValueError(f"frequencies must be an int >= 0, got {frequencies!r}")
        super().__init__(in_keys=[step_key], out_keys=[out_key])
        self.max_steps = max_steps
        self.step_key = step_key
        self.out_key = out_key
        self.frequencies = frequencies
        self.register_buffer(
            "_angular", torch.pi * torch.arange(1, frequencies + 1, dtype=torch.float32),
            persistent=False,
        )

    @property
    def width(self) -> int:
        """The feature's width, ``1 + 2 * frequencies``."""
        return 1 + 2 * self.frequencies

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        step_count = next_tensordict.get(self.step_key, None)
        if step_count is None:
            present = sorted(map(str, next_tensordict.keys(True, True)))
            raise KeyError(
                f"{type(self).__name__}: step counter {self.step_key!r} not found (keys present: "
                f"{present}); add torchrl.envs.StepCounter() before this transform"
            )
        tau = (step_count.to(torch.float32) / self.max_steps).clamp_(0.0, 1.0)
        if self.frequencies:
            angle = tau * self._angular.to(tau.device)
            tau = torch.cat([tau, angle.sin(), angle.cos()], dim=-1)
        return next_tensordict.set(self.out_key, tau)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.step_key not in observation_spec.keys(True, True):
            present = sorted(map(str, observation_spec.keys(True, True)))
            raise KeyError(
                f"{type(self).__name__}: step counter {self.step_key!r} is not in the observation "
                f"spec (keys present: {present}); add torchrl.envs.StepCounter() before this "
                "transform"
            )
        step_spec = observation_spec[self.step_key]
        observation_spec[self.out_key] = Bounded(
            low=-1.0, high=1.0, shape=(*step_spec.shape[:-1], self.width), dtype=torch.float32,
            device=step_spec.device,
        )
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(max_steps={self.max_steps}, step_key={self.step_key!r}, "
            f"out_key={self.out_key!r}, frequencies={self.frequencies})"
        )
