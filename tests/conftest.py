import os

import pytest
import torch

# Two cores, several test workers: one intra-op thread each keeps them from fighting.
torch.set_num_threads(1)
os.environ.setdefault("WANDB_MODE", "disabled")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def shared(tmp_path_factory):
    """Demos, expert and embedding of the recipe tests' tiny setup (``test_ddpg_recipe.tiny``),
    made once per test worker by a first short run and reused by every module's runs."""
    from test_ddpg_recipe import run_recipe, tiny

    root = tmp_path_factory.mktemp("shared")
    run_recipe(*tiny(root, root / "runs", "collector.total_frames=12", "eval.every_frames=0"))
    return root


def pytest_collection_modifyitems(items):
    """The tests marked ``slow`` first: under ``-n 2`` each worker starts on one and the rest
    fill in around them, instead of one worker ending the run alone on the longest."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


class Payload:
    """Unpickled, it makes the folder ``marker``: whether a loader ran code from a file (plant
    it with ``pickle.dumps(Payload(marker))`` or inside what ``torch.save`` writes)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import os

        return os.mkdir, (self.marker,)
