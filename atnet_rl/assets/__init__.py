"""Embedding checkpoints shipped with the package, so that the default DDPG run spends its time on
RL instead of training an embedding first.

``SHIPPED`` names, per architecture of the DDPG recipe (``embedding.architecture``), the file in
this folder, and ``SHIPPED_ENSEMBLE`` the members of the default run's reward ensemble
(``reward.ensemble``: the worst case of the shipped embedding's reward and theirs);
docs/results.md ("The shipped embedding") gives the command and data that reproduce each one.
Each holds the net (``config``, ``state_dict``) and what it was trained on (``cameras``,
``demo_seeds``, ``train_config``), without optimizer state.

Examples:
    >>> from atnet_rl.assets import shipped_checkpoint
    >>> shipped_checkpoint("atnet").name
    'atnet_pour_64px.pt'
    >>> shipped_checkpoint("resnet") is None
    True
    >>> [path.name for path in shipped_ensemble()]
    ['atnet_pour_64px_outcomes.pt', 'atnet_pour_64px_agents_r2.pt']
    >>> shipped_checkpoint("atnet", multi_view=True).name
    'atnet_pour_64px_mv3.pt'
"""

from __future__ import annotations

from pathlib import Path

from atnet_rl.files import torch_save
from atnet_rl.nets import load_embedding_net
from atnet_rl.nets.checkpoint import read_checkpoint

SHIPPED = {"atnet": "atnet_pour_64px.pt"}
SHIPPED_ENSEMBLE = ("atnet_pour_64px_outcomes.pt", "atnet_pour_64px_agents_r2.pt")
# Each of them fine-tuned from its own weights on the same episodes seen by three third-person
# cameras each (``third_person_views=3``), then again with the training episodes of DDPG runs on
# cross-view rewards added, seen the same way (``record_agent_demos.py --third-person-views 3``):
# for an expert filmed from another camera than the agent's, whose distance to the agent's frames
# the one-view training leaves large, and whose states those agents found to game.
MULTI_VIEW = {
    "atnet_pour_64px.pt": "atnet_pour_64px_mv3.pt",
    "atnet_pour_64px_outcomes.pt": "atnet_pour_64px_outcomes_mv3.pt",
    "atnet_pour_64px_agents_r2.pt": "atnet_pour_64px_agents_r2_mv3.pt",
}
FOLDER = Path(__file__).parent

# What a shipped file keeps of a trainer's checkpoint (atnet_rl.embedding_trainer); the rest
# (optimizer, RNG states) only matters to resume training.
KEPT_KEYS = ("architecture", "config", "state_dict", "cameras", "demo_seeds", "rendering",
             "train_config", "name", "step", "best_val_error", "best_step", "history")


def shipped_checkpoint(architecture: str, multi_view: bool = False) -> Path | None:
    """The shipped checkpoint of ``architecture`` (``"atnet"``, ``"tcn"``), None if none ships;
    ``multi_view``: its fine-tuned version (``MULTI_VIEW``)."""
    name = SHIPPED.get(architecture)
    if name is None:
        return None
    return FOLDER / (MULTI_VIEW[name] if multi_view else name)


def shipped_ensemble(multi_view: bool = False) -> list[Path]:
    """The shipped reward-ensemble members, in ``reward.ensemble`` order; ``multi_view``: their
    fine-tuned versions."""
    return [FOLDER / (MULTI_VIEW[name] if multi_view else name) for name in SHIPPED_ENSEMBLE]


def ship(source: str | Path, architecture: str, target: str | Path | None = None) -> Path:
    """Write the trainer checkpoint ``source`` (a ``best.pt``) as ``architecture``'s shipped
    checkpoint (or to ``target``), keeping only ``KEPT_KEYS``; returns the written path. Raises
    ValueError when it names no cameras (the env could not check it) or is not
    ``architecture``."""
    checkpoint = read_checkpoint(source)
    net = load_embedding_net(checkpoint)
    target = Path(target) if target is not None else shipped_checkpoint(architecture)
    if target is None or net.architecture.lower() != architecture:
        raise ValueError(f"{source} holds a {net.architecture}, not a shipped {architecture!r}")
    if not checkpoint.get("cameras"):
        raise ValueError(f"{source} names no training cameras: train it on recorded demos")
    torch_save({key: checkpoint[key] for key in KEPT_KEYS if key in checkpoint}, target)
    return target
