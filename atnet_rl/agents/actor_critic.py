"""DDPG's deterministic actor, its Q critic and the exploration noise around the actor.

The shapes follow TorchRL's sota DDPG: the actor is an MLP on ``"observation"`` whose output
goes through :class:`~torchrl.modules.TanhModule` into the action spec's bounds; the critic is
an MLP on ``("observation", "action")`` (concatenated) writing ``"state_action_value"``.
Exploration wraps the actor in :class:`~torchrl.modules.OrnsteinUhlenbeckProcessModule` (the
DDPG paper's choice; needs ``"is_init"`` from :class:`~torchrl.envs.InitTracker`) or
:class:`~torchrl.modules.AdditiveGaussianModule`; both are identity under
``ExplorationType.DETERMINISTIC``.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl.data import Bounded
    >>> spec = Bounded(-1.0, 1.0, shape=(6,))
    >>> actor = make_actor(44, spec, hidden_sizes=(32, 32))
    >>> critic = make_critic(44, 6, hidden_sizes=(32, 32))
    >>> td = critic(actor(TensorDict(observation=torch.zeros(5, 44), batch_size=[5])))
    >>> td["action"].shape, td["state_action_value"].shape
    (torch.Size([5, 6]), torch.Size([5, 1]))
"""

from __future__ import annotations

from collections.abc import Sequence

from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import (
    MLP,
    AdditiveGaussianModule,
    OrnsteinUhlenbeckProcessModule,
    TanhModule,
    ValueOperator,
)

from atnet_rl.agents.keys import OBSERVATION_KEY

EXPLORATION_KINDS = ("ou", "gaussian")
ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def _activation(name: str) -> type[nn.Module]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]


def _mlp(in_features: int, out_features: int, hidden_sizes: Sequence[int], activation: str,
         layer_norm: bool) -> MLP:
    norm = {"norm_class": nn.LayerNorm,
            "norm_kwargs": [{"normalized_shape": width} for width in hidden_sizes]}
    return MLP(in_features=in_features, out_features=out_features, num_cells=list(hidden_sizes),
               activation_class=_activation(activation), **(norm if layer_norm else {}))


def make_actor(
    observation_dim: int,
    action_spec: TensorSpec,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    layer_norm: bool = False,
) -> TensorDictSequential:
    """The deterministic policy ``observation -> action`` bounded by ``action_spec``.

    Args:
        observation_dim (int): width of the ``"observation"`` vector.
        action_spec (TensorSpec): the env's (unbatched) bounded action spec.
        hidden_sizes (sequence of int): MLP hidden widths. Defaults to ``(256, 256)``.
        activation (str): ``"relu"``, ``"tanh"`` or ``"elu"``. Defaults to ``"relu"``.
        layer_norm (bool): a LayerNorm after every hidden layer (before the activation), which
            keeps the features' scale fixed while the inputs' statistics drift. Defaults to
            ``False``.
    """
    net = _mlp(observation_dim, action_spec.shape[-1], hidden_sizes, activation, layer_norm)
    return TensorDictSequential(
        TensorDictModule(net, in_keys=[OBSERVATION_KEY], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )


def make_critic(
    observation_dim: int,
    action_dim: int,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    layer_norm: bool = False,
) -> ValueOperator:
    """The Q function ``(observation, action) -> state_action_value``.

    Args:
        observation_dim (int): width of the ``"observation"`` vector.
        action_dim (int): width of the action.
        hidden_sizes (sequence of int): MLP hidden widths. Defaults to ``(256, 256)``.
        activation (str): ``"relu"``, ``"tanh"`` or ``"elu"``. Defaults to ``"relu"``.
        layer_norm (bool): see :func:`make_actor`. Defaults to ``False``.
    """
    net = _mlp(observation_dim + action_dim, 1, hidden_sizes, activation, layer_norm)
    return ValueOperator(net, in_keys=[OBSERVATION_KEY, "action"])


def make_exploration_policy(
    actor: TensorDictSequential,
    action_spec: TensorSpec,
    kind: str = "ou",
    sigma: float = 0.2,
    sigma_end: float = 0.05,
    annealing_frames: int = 10_000,
    theta: float = 0.15,
    dt: float = 0.01,
) -> TensorDictSequential:
    """``actor`` followed by its exploration noise; ``policy[-1].step(frames)`` anneals it.

    Args:
        actor (TensorDictSequential): from :func:`make_actor`.
        action_spec (TensorSpec): the env's (unbatched) action spec; noisy actions are clipped
            to it so the critic only sees feasible actions.
        kind (str): ``"ou"`` (Ornstein-Uhlenbeck, temporally correlated) or ``"gaussian"``.
        sigma (float): noise scale at the start (OU ``sigma``; Gaussian ``std``).
        sigma_end (float): noise scale once annealed. For OU it is the ``eps`` factor times
            ``sigma`` that anneals, so ``sigma_end / sigma`` is the final factor.
        annealing_frames (int): frames over which the noise goes from ``sigma`` to
            ``sigma_end``.
        theta (float): OU mean-reversion rate.
        dt (float): OU time step: ``x += theta (0 - x) dt + sigma sqrt(dt) N(0, 1)`` each env
            step. TorchRL's (and OpenAI Baselines') 0.01 makes it a slow random walk from 0 at
            each reset (std ``sigma sqrt(0.01 t)`` after t steps: 0.19 at step 40 for sigma
            0.3); 1 is the per-step process of the DDPG paper's constants (stationary std
            ``sigma / sqrt(2 theta)``, correlated over about ``1 / theta`` steps).
    """
    if kind not in EXPLORATION_KINDS:
        raise ValueError(f"exploration kind must be one of {EXPLORATION_KINDS}, got {kind!r}")
    if not dt > 0:
        raise ValueError(f"the OU time step dt must be > 0, got {dt}")
    if not 0 < sigma_end <= sigma:
        raise ValueError(f"need 0 < sigma_end <= sigma, got sigma={sigma}, sigma_end={sigma_end}")
    if kind == "ou":
        noise = OrnsteinUhlenbeckProcessModule(
            spec=action_spec,
            eps_init=1.0,
            eps_end=sigma_end / sigma,
            annealing_num_steps=annealing_frames,
            sigma=sigma,
            theta=theta,
            dt=dt,
            safe=True,
        )
    else:
        noise = AdditiveGaussianModule(
            spec=action_spec,
            sigma_init=1.0,
            sigma_end=sigma_end / sigma,
            annealing_num_steps=annealing_frames,
            std=sigma,
            safe=True,
        )
    return TensorDictSequential(actor, noise)
