import os

import pytest
import torch

# Two cores, several test workers: one intra-op thread each keeps them from fighting.
torch.set_num_threads(1)
os.environ.setdefault("WANDB_MODE", "disabled")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
