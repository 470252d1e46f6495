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
    >>> shipped_checkpoint("atnet", "multi_view").name
    'atnet_pour_64px_mv3.pt'
    >>> [path.name for path in shipped_ensemble("multi_scene")]
    ['atnet_pour_64px_outcomes_mv3s.pt', 'atnet_pour_64px_agents_r2_mv3s.pt']
"""

from __future__ import annotations

from pathlib import Path

from atnet_rl.files import torch_save
from atnet_rl.nets import load_embedding_net
from atnet_rl.nets.checkpoint import read_checkpoint

SHIPPED = {"atnet": "atnet_pour_64px.pt"}
SHIPPED_ENSEMBLE = ("atnet_pour_64px_outcomes.pt", "atnet_pour_64px_agents_r2.pt")
# The sets of the three (embedding.shipped of the DDPG recipe), by the suffix of their files.
# multi_view: each of them fine-tuned from its own weights on the same episodes seen by three
# third-person cameras each (``third_person_views=3``), then again with the training episodes of
# DDPG runs on cross-view rewards added, seen the same way (``record_agent_demos.py
# --third-person-views 3``): for an expert filmed from another camera than the agent's, whose
# distance to the agent's frames the one-view training leaves large, and whose states those
# agents found to game. multi_scene: each multi_view one fine-tuned again on the same data with
# the successful demos' frames of one time step as positives of one another
# (``data.align_successes``), so that pours in different scenes (robot base, target cup) lie
# together: for an expert video of another scene than the agent's (``env.layout=random``).
SHIPPED_SETS = {"one_view": "", "multi_view": "_mv3", "multi_scene": "_mv3s"}
FOLDER = Path(__file__).parent

# What a shipped file keeps of a trainer's checkpoint (atnet_rl.embedding_trainer); the rest
# (optimizer, RNG states) only matters to resume training.
KEPT_KEYS = ("architecture", "config", "state_dict", "cameras", "demo_seeds", "rendering",
             "train_config", "name", "step", "best_val_error", "best_step", "history")


def _in_set(name: str, shipped_set: str) -> Path:
    if shipped_set not in SHIPPED_SETS:
        raise ValueError(f"no shipped set {shipped_set!r}; expected one of {list(SHIPPED_SETS)}")
    stem, suffix = name.rsplit(".", 1)
    return FOLDER / f"{stem}{SHIPPED_SETS[shipped_set]}.{suffix}"


def shipped_checkpoint(architecture: str, shipped_set: str = "one_view") -> Path | None:
    """The shipped checkpoint of ``architecture`` (``"atnet"``, ``"tcn"``) in ``shipped_set``
    (``SHIPPED_SETS``), None if none ships."""
    name = SHIPPED.get(architecture)
    return None if name is None else _in_set(name, shipped_set)


def shipped_ensemble(shipped_set: str = "one_view") -> list[Path]:
    """The shipped reward-ensemble members of ``shipped_set``, in ``reward.ensemble`` order."""
    return [_in_set(name, shipped_set) for name in SHIPPED_ENSEMBLE]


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
