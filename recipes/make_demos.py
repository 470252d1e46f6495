"""Record the pour world's multi-view demo dataset (``envs.make_dataset``).

Arguments are ``key=value`` pairs naming ``envs.make_dataset`` parameters or demo counts of
``envs.dataset.DatasetPreset`` (``train``, ``train_failed``, ``train_play``, ``val``, ``test``,
``test_unseen``), which replace those of ``preset``; demos already under ``root`` are kept, so a
rerun finishes an interrupted one, and adding play demos to a recorded dataset records only them.

``train_play=N`` adds N play demos to train (random and perturbed-expert arm motions, half each,
from the seen cameras; see ``envs.play``), so that the embedding also sees poses that are not
the expert's.

Examples:
    python recipes/make_demos.py                                   # runs/datasets/pour, default
    python recipes/make_demos.py root=runs/datasets/pour_paper preset=paper workers=2
    python recipes/make_demos.py image_size=96 seed=1
    python recipes/make_demos.py train_play=20                     # default + 20 play demos
"""

from __future__ import annotations

import dataclasses
import inspect
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python recipes/make_demos.py` from a checkout without install
    sys.path.insert(0, str(ROOT))

import envs  # noqa: E402
from envs.dataset import DATASET_PRESETS, DatasetPreset  # noqa: E402

DEFAULT_ROOT = "runs/datasets/pour"
COUNTS = [f.name for f in dataclasses.fields(DatasetPreset)]


def parse(argv: list[str]) -> dict[str, object]:
    """``key=value`` strings -> make_dataset keyword arguments, typed like the defaults; demo
    counts (``COUNTS``) replace those of the named preset (``preset`` becomes a DatasetPreset)."""
    params = inspect.signature(envs.make_dataset).parameters
    kwargs: dict[str, object] = {"root": DEFAULT_ROOT}
    counts: dict[str, int] = {}
    valid = sorted([*params, *COUNTS])
    for item in argv:
        key, sep, value = item.partition("=")
        if not sep or key not in valid:
            raise SystemExit(f"bad argument {item!r}: expected key=value with key in {valid}")
        if key in COUNTS:
            try:
                counts[key] = int(value)
            except ValueError:
                raise SystemExit(f"{key} must be an integer, got {value!r}") from None
            continue
        default = params[key].default
        if isinstance(default, bool):
            if value.lower() not in ("true", "false", "1", "0"):
                raise SystemExit(f"{key} must be true or false, got {value!r}")
            kwargs[key] = value.lower() in ("true", "1")
        elif isinstance(default, int):
            try:
                kwargs[key] = int(value)
            except ValueError:
                raise SystemExit(f"{key} must be an integer, got {value!r}") from None
        else:
            kwargs[key] = value
    if counts:
        name = kwargs.get("preset", params["preset"].default)
        if name not in DATASET_PRESETS:
            raise SystemExit(f"unknown preset {name!r}; expected one of {sorted(DATASET_PRESETS)}")
        try:
            kwargs["preset"] = dataclasses.replace(DATASET_PRESETS[name], **counts)
        except ValueError as err:
            raise SystemExit(str(err)) from None
    return kwargs


def main() -> None:
    kwargs = parse(sys.argv[1:])
    root = envs.make_dataset(**kwargs)
    print(f"demos in {root}")


if __name__ == "__main__":
    main()
