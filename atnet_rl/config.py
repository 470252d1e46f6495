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

With ``schema`` (a dataclass with one dataclass field per block, e.g.
:class:`atnet_rl.ddpg_recipe.config.DDPGConfig`), the config is an OmegaConf structured config:
the YAML file stays the documented source of every default (its leaves must be exactly the
schema's, so the two cannot drift), the schema gives each key its type. Every layer is checked
against it: ``"7"`` or ``7`` for an ``int`` key is ``7``, ``1e-3`` for a ``float`` key is
``0.001``, and a value of the wrong type (``1`` for a ``bool``, ``1.5`` for an ``int``, ``null``
for a key that is not ``Optional``) is a :class:`ConfigError` naming the key, the value and the
expected type.

Examples:
    >>> cfg = load_config("recipes/configs/ddpg_pour.yaml", ["seed=3"])  # doctest: +SKIP
    >>> cfg.seed  # doctest: +SKIP
    3
    >>> parse_cli(["config=tcn", "seed=1", "runs/x/best.pt"])
    ('tcn', ['seed=1'], ['runs/x/best.pt'])
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import functools
import inspect
import os
import sys
import types
import typing
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import (
    ConfigAttributeError,
    ConfigKeyError,
    MissingMandatoryValue,
    ValidationError,
)

from atnet_rl.files import write_text

PRESETS_KEY = "presets"
EXTENDS_KEY = "extends"


class InputError(ValueError):
    """An input the user gave (a key's value, a file or directory they named) that cannot be
    used; the message names the key or the file. A recipe's command line (:func:`run_cli`) ends
    with it as one line, not a traceback."""


class ConfigError(InputError):
    """A config file or override that cannot be applied; the message names the key."""


class MissingFileError(InputError, FileNotFoundError):
    """A file the user named (or one a run directory names) does not exist; the message names the
    key or the file. A :class:`FileNotFoundError` too, for callers that catch that."""


def leaf_keys(cfg: DictConfig, prefix: str = "") -> list[str]:
    """All dotted leaf keys of ``cfg``."""
    keys = []
    for key in cfg.keys():
        dotted = f"{prefix}{key}"
        # A schema's key without a value yet ('???') is a leaf; reading it would raise.
        value = None if OmegaConf.is_missing(cfg, key) else cfg[key]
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


def schema_keys(schema: type) -> list[str]:
    """All dotted leaf keys a schema dataclass declares (``env.image_size``, ...)."""
    return leaf_keys(OmegaConf.structured(schema))


@functools.cache
def _field_types(schema: type) -> dict[str, Any]:
    return typing.get_type_hints(schema)


def _declared_type(cfg: DictConfig, key: str) -> Any:
    """The schema's type of ``key`` (``int``, ``list[int]``, ``str | None``); None if untyped."""
    parent_key, _, leaf = key.rpartition(".")
    parent = OmegaConf.select(cfg, parent_key) if parent_key else cfg
    if not isinstance(parent, DictConfig):
        return None
    schema = OmegaConf.get_type(parent)
    if not (isinstance(schema, type) and dataclasses.is_dataclass(schema)):
        return None
    return _field_types(schema).get(leaf)


def _split_optional(annotation: Any) -> tuple[Any, bool]:
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0], len(args) < len(typing.get_args(annotation))
    return annotation, False


_NAMES = {
    bool: ("true or false", "booleans"),
    int: ("an int", "ints"),
    float: ("a number", "numbers"),
    str: ("a string", "strings"),
}


def describe_type(annotation: Any) -> str:
    """``int | None`` -> ``"an int or null"``, ``list[int]`` -> ``"a list of ints"``, an
    :class:`~enum.Enum` -> ``"one of ['a', 'b']"``."""
    inner, optional = _split_optional(annotation)
    if isinstance(inner, type) and issubclass(inner, enum.Enum):
        text = f"one of {[member.name for member in inner]}"
    elif typing.get_origin(inner) in (list, tuple):
        (item,) = typing.get_args(inner)[:1] or (Any,)
        text = f"a list of {_NAMES.get(item, (None, 'values'))[1]}"
    elif dataclasses.is_dataclass(inner):
        text = "a block of keys"
    else:
        text = _NAMES.get(inner, (getattr(inner, "__name__", str(inner)),))[0]
    return f"{text} or null" if optional else text


def _not_strictly(value: Any, annotation: Any) -> bool:
    """A mismatch OmegaConf would convert silently: ``1`` or ``"maybe"`` for a ``bool``
    (OmegaConf reads them as true), ``true`` for a ``str`` (it would become ``"True"``)."""
    inner, optional = _split_optional(annotation)
    if value is None:
        return False  # OmegaConf refuses null for a key that is not Optional
    if inner is bool:
        return not isinstance(value, bool)
    if inner is str:
        return isinstance(value, bool)
    if typing.get_origin(inner) in (list, tuple) and isinstance(value, list | tuple | ListConfig):
        (item,) = typing.get_args(inner)[:1] or (Any,)
        return any(_not_strictly(v, item) for v in value)
    return False


def _show(value: Any) -> str:
    if isinstance(value, DictConfig | ListConfig):
        value = OmegaConf.to_container(value)
    return "null" if value is None else repr(value)


def _type_error(key: str, value: Any, annotation: Any, source: str) -> ConfigError:
    return ConfigError(f"{key} must be {describe_type(annotation)}, got {_show(value)} ({source})")


def _exists(cfg: DictConfig, key: str) -> bool:
    try:
        return OmegaConf.select(cfg, key, default=_MISSING, throw_on_missing=True) is not _MISSING
    except MissingMandatoryValue:
        return True  # a schema's key that has no value yet


def _set(cfg: DictConfig, key: str, value: Any, source: str) -> None:
    # A layer may only change keys that exist: a typo must not create a setting nobody reads.
    if not _exists(cfg, key):
        raise _unknown_key_error(key, cfg, source)
    annotation = _declared_type(cfg, key)
    if annotation is not None and _not_strictly(value, annotation):
        raise _type_error(key, value, annotation, source)
    try:
        OmegaConf.update(cfg, key, value, merge=False)
    except (ConfigKeyError, ConfigAttributeError) as err:
        raise _unknown_key_error(key, cfg, source) from err
    except ValidationError as err:
        if annotation is not None:
            raise _type_error(key, value, annotation, source) from None
        reason = str(err).splitlines()[0]
        raise ConfigError(f"{key}: {reason}, got {_show(value)} ({source})") from None


def _check_complete(cfg: DictConfig, schema: type, where: str) -> None:
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ConfigError(
            f"{where} gives no value for {missing}, which {schema.__qualname__} declares; every "
            "key of the schema needs its (commented) default in the YAML file"
        )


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
    """Set dotted ``key=value`` pairs in place; OmegaConf's dotlist parser reads each value as
    YAML (``3`` is an int), except that an empty value is the empty string (not null)."""
    for text in overrides:
        key, raw = _split_override(text)
        parsed = OmegaConf.from_dotlist([f"{key}={raw}"])
        value = OmegaConf.select(parsed, key) if raw.strip() else ""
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
    schema: type | None = None,
) -> DictConfig:
    """The resolved config of the YAML file ``path`` (see the module docstring for the layers).

    Args:
        path: the job's YAML file.
        overrides: ``key=value`` strings, ``preset=NAME`` among them.
        layers: YAML files, or names of YAML files beside ``path`` (``"tcn"`` is ``tcn.yaml``),
            applied after the preset; each may only hold keys that exist.
        schema: a dataclass declaring every key's type (one dataclass field per block, each
            leaf ``= MISSING``: the defaults are the YAML file's); None: untyped.

    Returns:
        The resolved config, in struct mode (reading or writing an unknown key raises); with a
        schema, a structured config whose values have the declared types.

    Raises:
        ConfigError: a missing file, a malformed override, an unknown key, preset or layer (named,
            with the nearest valid key or the available names); with a schema, a value of the
            wrong type (naming the key, the value and the type) or a key the files lack.
    """
    path = Path(path)
    cfg = _read_chain(path)
    presets = cfg.pop(PRESETS_KEY, None) or {}
    if schema is not None:
        typed = OmegaConf.structured(schema)
        apply_layer(typed, cfg, source=f"config file {path}")
        _check_complete(typed, schema, f"config file {path}")
        cfg = typed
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
    if schema is not None:
        _check_complete(cfg, schema, "the config (a layer or override set '???')")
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


def run_cli(main: Callable[[list[str]], Any], argv: Sequence[str], doc: str | None,
            config: str | os.PathLike) -> None:
    """A recipe's command line: ``main(argv)``, except that ``-h`` / ``--help`` prints ``doc``
    (the recipe's docstring) and where its keys are documented, and that an :class:`InputError`
    (a key, value, file or run directory that cannot work: :class:`ConfigError` and the others)
    ends the process with its message on one line and exit status 2, as argparse does, instead
    of a traceback."""
    argv = list(argv)
    if any(arg in ("-h", "--help") for arg in argv):
        print(inspect.cleandoc(doc or ""))
        print(f"\nEvery key of {config} (each one commented there) is overridable as key=value.")
        return
    try:
        main(argv)
    except InputError as err:
        message = " ".join(str(err).split())  # one line, whatever the message holds
        print(f"{Path(sys.argv[0]).name}: error: {message}", file=sys.stderr)
        raise SystemExit(2) from None


def save_config(cfg: DictConfig, path: str | os.PathLike) -> None:
    """Write the resolved config atomically (:func:`atnet_rl.files.write_text`)."""
    write_text(path, OmegaConf.to_yaml(cfg, resolve=True))


def to_dict(cfg: DictConfig) -> dict[str, Any]:
    """A plain ``dict`` copy of ``cfg`` (for checkpoints and loggers)."""
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)  # type: ignore[return-value]
