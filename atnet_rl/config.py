"""YAML configs with ``key=value`` command-line overrides.

Recipes keep one YAML file per job under ``recipes/configs/``, one block per component. A user
overrides any leaf from the command line with dotted keys, the way TorchRL's sota-implementations
do with hydra (``python recipes/ddpg_pour.py collector.frames=2000 env.image_size=96``), and picks a
named preset from the file's ``presets`` block with ``preset=NAME``. An unknown key is an error that
names the key and the nearest valid one, before any work starts.

Examples:
    >>> cfg = load_config("recipes/configs/ddpg_pour.yaml", ["seed=3"])  # doctest: +SKIP
    >>> cfg.seed  # doctest: +SKIP
    3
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


class ConfigError(ValueError):
    """A config file or override that cannot be applied; the message names the key."""


def leaf_keys(cfg: DictConfig, prefix: str = "") -> list[str]:
    """All dotted leaf keys of ``cfg`` (the ``presets`` block excluded)."""
    keys = []
    for key, value in cfg.items():
        if not prefix and key == PRESETS_KEY:
            continue
        dotted = f"{prefix}{key}"
        if isinstance(value, DictConfig):
            keys.extend(leaf_keys(value, dotted + "."))
        else:
            keys.append(dotted)
    return keys


def _unknown_key_error(key: str, cfg: DictConfig, source: str) -> ConfigError:
    valid = leaf_keys(cfg)
    near = difflib.get_close_matches(key, valid, n=1, cutoff=0.0)
    hint = f"; did you mean '{near[0]}'?" if near else ""
    return ConfigError(f"unknown config key '{key}' ({source}){hint}")


def _split_override(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override '{text}' is not of the form key=value")
    return key.strip(), value


def _set(cfg: DictConfig, key: str, value: Any, source: str) -> None:
    if key.startswith(PRESETS_KEY) or OmegaConf.select(cfg, key, default=_MISSING) is _MISSING:
        raise _unknown_key_error(key, cfg, source)
    try:
        OmegaConf.update(cfg, key, value, merge=False)
    except (ConfigKeyError, ConfigAttributeError) as err:
        raise _unknown_key_error(key, cfg, source) from err


_MISSING = object()


def apply_overrides(
    cfg: DictConfig, overrides: Iterable[str], source: str = "command line"
) -> None:
    """Set dotted ``key=value`` pairs in place; values are parsed as YAML (``3`` is an int)."""
    for text in overrides:
        key, raw = _split_override(text)
        value = OmegaConf.create(f"v: {raw}").v if raw.strip() else ""
        _set(cfg, key, value, source)


def load_config(path: str | os.PathLike, overrides: Sequence[str] = ()) -> DictConfig:
    """Load a YAML config, apply ``preset=NAME`` (if given) and then the other overrides.

    Args:
        path: the YAML file.
        overrides: ``key=value`` strings; ``preset=NAME`` merges the file's ``presets.NAME``
            block first, whatever its position in the list.

    Returns:
        The resolved config, in struct mode (reading or writing an unknown key raises).

    Raises:
        ConfigError: the file is missing, an override is malformed, a key or preset is unknown.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    cfg = OmegaConf.load(path)
    if not isinstance(cfg, DictConfig):
        raise ConfigError(f"config file {path} does not hold a mapping")
    OmegaConf.set_struct(cfg, True)
    presets = cfg.get(PRESETS_KEY) or {}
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
        for dotted, value in _flatten(presets[name]):
            _set(cfg, dotted, value, source=f"preset '{name}' of {path}")
    apply_overrides(cfg, rest)
    return cfg


def _flatten(node: Any, prefix: str = "") -> list[tuple[str, Any]]:
    if isinstance(node, DictConfig):
        items = []
        for key, value in node.items():
            items.extend(_flatten(value, f"{prefix}{key}."))
        return items
    return [(prefix[:-1], node)]


def save_config(cfg: DictConfig, path: str | os.PathLike) -> None:
    """Write the resolved config atomically (temp file, then rename)."""
    write_text(path, OmegaConf.to_yaml(cfg, resolve=True))


def to_dict(cfg: DictConfig) -> dict[str, Any]:
    """A plain ``dict`` copy of ``cfg`` (for checkpoints and loggers)."""
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
