import os

import pytest
import torch

# Two cores, several test workers: one intra-op thread each keeps them from fighting.
torch.set_num_threads(1)
os.environ.setdefault("WANDB_MODE", "disabled")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


class Payload:
    """Unpickled, it makes the folder ``marker``: whether a loader ran code from a file (plant
    it with ``pickle.dumps(Payload(marker))`` or inside what ``torch.save`` writes)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import os

        return os.mkdir, (self.marker,)
