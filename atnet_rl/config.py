"""YAML configs with ``key=value`` command-line overrides: one loader for every recipe.

Recipes keep one YAML file per job under ``recipes/configs/``, one block per component. A user
overrides any leaf from the command line with dotted keys, the way TorchRL's sota-implementations
do with hydra (``python recipes/ddpg_pour.py collector.total_frames=2000 env.image_size=96``). An
unknown key is an error that names the key and the nearest valid one, before any work starts.

:func:`load_config` builds the resolved config from these layers, in order:

1. the ``extends`` chain: a file holding ``extends: base.yaml`` (a path relative to its folder)
   is merged over that file, and may add blocks of its own (``compare.yaml`` adds ``compare``);
2. the preset rule: ``preset=NAME`` among the overrides applies the ``presets.NAME`` block of the
   merged files, whatever its position in the list (``presets`` itself is not part of the
   resolved config);
3. ``layers``: YAML files holding only keys that already exist (``config=tcn`` of the embedding
   recipes is the layer ``tcn.yaml`` beside the file); the preset comes before them so that a
   variant's defining keys (``resnet``'s backbone) survive ``preset=paper``;
4. the other ``key=value`` overrides.

Examples:
    >>> cfg = load_config("recipes/configs/ddpg_pour.yaml", ["seed=3"])  # doctest: +SKIP
    >>> cfg.seed  # doctest: +SKIP
    3
    >>> parse_cli(["config=tcn", "seed=1", "runs/x/best.pt"])
    ('tcn', ['seed=1'], ['runs/x/best.pt'])
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError

from atnet_rl.files import write_text

PRESETS_KEY = "presets"
EXTENDS_KEY = "extends"


class ConfigError(ValueError):
    """A config file or override that cannot be applied; the message names the key."""


def leaf_keys(cfg: DictConfig, prefix: str = "") -> list[str]:
    """All dotted leaf keys of ``cfg``."""
    keys = []
    for key, value in cfg.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, DictConfig):
            keys.extend(leaf_keys(value, dotted + "."))
        else:
            keys.append(dotted)
    return keys


def _unknown_key_error(key: str, cfg: DictConfig, source: str) -> ConfigError:
    near = difflib.get_close_matches(key, leaf_keys(cfg), n=1, cutoff=0.0)
    hint = f"; did you mean '{near[0]}'?" if near else ""
    return ConfigError(f"unknown config key '{key}' ({source}){hint}")


def _split_override(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override '{text}' is not of the form key=value")
    return key.strip(), value


_MISSING = object()


def _set(cfg: DictConfig, key: str, value: Any, source: str) -> None:
    # A layer may only change keys that exist: a typo must not create a setting nobody reads.
    if OmegaConf.select(cfg, key, default=_MISSING) is _MISSING:
        raise _unknown_key_error(key, cfg, source)
    try:
        OmegaConf.update(cfg, key, value, merge=False)
    except (ConfigKeyError, ConfigAttributeError) as err:
        raise _unknown_key_error(key, cfg, source) from err


def _leaves(node: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """``(dotted key, value)`` for every leaf of a nested block."""
    if isinstance(node, DictConfig):
        items = []
        for key, value in node.items():
            items.extend(_leaves(value, f"{prefix}{key}."))
        return items
    return [(prefix[:-1], node)]


def apply_layer(cfg: DictConfig, layer: DictConfig, source: str) -> None:
    """Set every leaf of ``layer`` in ``cfg`` in place (only existing keys)."""
    for key, value in _leaves(layer):
        _set(cfg, key, value, source)


def apply_overrides(
    cfg: DictConfig, overrides: Iterable[str], source: str = "command line"
) -> None:
    """Set dotted ``key=value`` pairs in place; values are parsed as YAML (``3`` is an int)."""
    for text in overrides:
        key, raw = _split_override(text)
        value = OmegaConf.create(f"v: {raw}").v if raw.strip() else ""
        _set(cfg, key, value, source)


def _read_yaml(path: Path) -> DictConfig:
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    node = OmegaConf.load(path)
    if not isinstance(node, DictConfig):
        raise ConfigError(f"config file {path} does not hold a mapping")
    return node


def _read_chain(path: Path, seen: tuple[Path, ...] = ()) -> DictConfig:
    """``path`` merged over the file its ``extends`` key names (recursively)."""
    if path.resolve() in seen:
        raise ConfigError(f"config file {path} extends itself through {[str(p) for p in seen]}")
    node = _read_yaml(path)
    parent = node.pop(EXTENDS_KEY, None)
    if parent is None:
        return node
    base = _read_chain(path.parent / str(parent), (*seen, path.resolve()))
    return OmegaConf.merge(base, node)  # type: ignore[return-value]


def _layer_file(folder: Path, name: str | os.PathLike, excluded: set[str]) -> Path:
    """A layer given as a YAML path, or as the name of a file in ``folder``."""
    path = Path(name)
    if path.suffix in (".yaml", ".yml") and path.is_file():
        return path
    path = folder / f"{name}.yaml"
    if not path.is_file():
        names = sorted(p.stem for p in folder.glob("*.yaml") if p.name not in excluded)
        raise ConfigError(f"no config '{name}': {path} does not exist; available: {names}")
    return path


def load_config(
    path: str | os.PathLike,
    overrides: Sequence[str] = (),
    layers: Sequence[str | os.PathLike] = (),
) -> DictConfig:
    """The resolved config of the YAML file ``path`` (see the module docstring for the layers).

    Args:
        path: the job's YAML file.
        overrides: ``key=value`` strings, ``preset=NAME`` among them.
        layers: YAML files, or names of YAML files beside ``path`` (``"tcn"`` is ``tcn.yaml``),
            applied after the preset; each may only hold keys that exist.

    Returns:
        The resolved config, in struct mode (reading or writing an unknown key raises).

    Raises:
        ConfigError: a missing file, a malformed override, an unknown key, preset or layer (named,
            with the nearest valid key or the available names).
    """
    path = Path(path)
    cfg = _read_chain(path)
    presets = cfg.pop(PRESETS_KEY, None) or {}
    OmegaConf.set_struct(cfg, True)
    rest = []
    for text in overrides:
        key, name = _split_override(text)
        if key != "preset":
            rest.append(text)
            continue
        if name not in presets:
            raise ConfigError(
                f"unknown preset '{name}' in {path}; available: {sorted(presets) or 'none'}"
            )
        apply_layer(cfg, presets[name], source=f"preset '{name}' of {path}")
    for layer in layers:
        file = _layer_file(path.parent, layer, excluded={path.name})
        apply_layer(cfg, _read_yaml(file), source=f"layer file {file}")
    apply_overrides(cfg, rest)
    return cfg


def parse_cli(argv: Sequence[str]) -> tuple[str | None, list[str], list[str]]:
    """Split recipe arguments into (``config=NAME`` value, ``key=value`` overrides, positionals)."""
    variant, overrides, positional = None, [], []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep:
            positional.append(arg)
        elif key == "config":
            variant = value
        else:
            overrides.append(arg)
    return variant, overrides, positional


def save_config(cfg: DictConfig, path: str | os.PathLike) -> None:
    """Write the resolved config atomically (:func:`atnet_rl.files.write_text`)."""
    write_text(path, OmegaConf.to_yaml(cfg, resolve=True))


def to_dict(cfg: DictConfig) -> dict[str, Any]:
    """A plain ``dict`` copy of ``cfg`` (for checkpoints and loggers)."""
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
