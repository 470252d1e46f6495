"""Record the pour world's multi-view demo dataset (``envs.make_dataset``).

Arguments are ``key=value`` pairs naming ``envs.make_dataset`` parameters; demos already under
``root`` are kept, so a rerun finishes an interrupted one.

Examples:
    python recipes/make_demos.py                                   # runs/datasets/pour, default
    python recipes/make_demos.py root=runs/datasets/pour_paper preset=paper workers=2
    python recipes/make_demos.py image_size=96 seed=1
"""

from __future__ import annotations

import inspect
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python recipes/make_demos.py` from a checkout without install
    sys.path.insert(0, str(ROOT))

import envs  # noqa: E402

DEFAULT_ROOT = "runs/datasets/pour"


def parse(argv: list[str]) -> dict[str, object]:
    """``key=value`` strings -> make_dataset keyword arguments, typed like the defaults."""
    params = inspect.signature(envs.make_dataset).parameters
    kwargs: dict[str, object] = {"root": DEFAULT_ROOT}
    for item in argv:
        key, sep, value = item.partition("=")
        if not sep or key not in params:
            raise SystemExit(
                f"bad argument {item!r}: expected key=value with key in {sorted(params)}"
            )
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
    return kwargs


def main() -> None:
    kwargs = parse(sys.argv[1:])
    root = envs.make_dataset(**kwargs)
    print(f"demos in {root}")


if __name__ == "__main__":
    main()
