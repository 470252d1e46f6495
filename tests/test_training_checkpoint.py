"""The agent checkpoint as data: nothing in a run directory is unpickled or followed outside it,
and a save killed at any instant leaves a checkpoint that loads (TrainingCheckpoint, real
TorchRL buffers, real SIGKILLs)."""

import os
import pickle
import random
import signal
import time
from pathlib import Path

import pytest
import torch
from conftest import Payload
from forked import zygote
from tensordict import TensorDict

from atnet_rl.agents import Progress, TrainingCheckpoint, load_training_state
from atnet_rl.files import torch_save
from atnet_rl.nets import ATNet, read_checkpoint
from atnet_rl.nets.checkpoint import CheckpointError
from atnet_rl.replay import make_replay_buffer
from atnet_rl.replay_files import UnsafeDataError


def filled_buffer(rows: int = 64):
    buffer = make_replay_buffer(capacity=4 * rows, batch_size=8)
    buffer.extend(TensorDict(observation=torch.arange(rows, dtype=torch.float32).unsqueeze(-1),
                             td_error=torch.rand(rows), batch_size=[rows]))
    return buffer


def saved_run(run: Path) -> TrainingCheckpoint:
    checkpoint = TrainingCheckpoint(run)
    run.mkdir(parents=True, exist_ok=True)
    progress = Progress(frames=64)
    checkpoint.save(filled_buffer(), 64, progress=progress)
    return checkpoint


def test_a_checkpoint_holding_a_pickled_object_is_refused_by_name_and_never_run(tmp_path):
    run = tmp_path / "run"
    checkpoint = saved_run(run)
    state = load_training_state(checkpoint.path)
    torch_save({**state, "progress": Payload(tmp_path / "ran")}, checkpoint.path)
    for read in (checkpoint.peek, lambda: checkpoint.load(filled_buffer(), progress=Progress())):
        with pytest.raises(CheckpointError, match=f"{checkpoint.path} is not a readable"):
            read()
        assert not (tmp_path / "ran").exists()
    embedding = tmp_path / "net.pt"
    ATNet(backbone="small", image_size=32).save(embedding)
    torch_save({**read_checkpoint(embedding), "config": Payload(tmp_path / "ran")}, embedding)
    with pytest.raises(CheckpointError, match=f"{embedding} is not a readable checkpoint"):
        read_checkpoint(embedding)
    assert not (tmp_path / "ran").exists()


def test_random_bytes_as_a_checkpoint_name_the_file_and_do_not_advise_unsafe_loading(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(os.urandom(4096))
    with pytest.raises(CheckpointError, match=f"{path} is not a readable") as raised:
        load_training_state(path)
    assert "weights_only=False" not in str(raised.value)


@pytest.mark.parametrize(("data", "raised"), [
    (b"\x80\x02a.", "IndexError"),  # APPEND on an empty stack
    (b"\x80\x02h\x05.", "KeyError"),  # a memo entry that was never put
    (b"\x80\x02X\x02\x00\x00\x00\xff\xfe.", "UnicodeDecodeError"),  # a string that is not UTF-8
])
def test_bytes_that_break_the_unpickler_are_an_unreadable_checkpoint(tmp_path, data, raised):
    """What os.urandom gives now and then: torch's restricted unpickler fails on such bytes with
    other errors than UnpicklingError, and each is the same one-line refusal."""
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(data)
    with pytest.raises(CheckpointError, match=f"{path} is not a readable .*\\({raised}\\)"):
        load_training_state(path)


def test_a_planted_pickle_in_the_buffer_directory_is_refused_and_never_run(tmp_path):
    run = tmp_path / "run"
    checkpoint = saved_run(run)
    directory = run / checkpoint.peek()["replay_buffer"]
    planted = directory / "prefetch.pkl"  # what TorchRL's loads would unpickle
    planted.write_bytes(pickle.dumps(Payload(tmp_path / "ran")))
    with pytest.raises(UnsafeDataError, match=f"{planted}: not a data file"):
        checkpoint.load(filled_buffer(), progress=Progress())
    assert not (tmp_path / "ran").exists()


@pytest.mark.parametrize("name", ["/elsewhere", "../elsewhere/replay_buffer_64", ".", 7])
def test_a_checkpoint_naming_a_buffer_outside_its_run_is_refused(tmp_path, name):
    saved_run(tmp_path / "elsewhere")  # a complete buffer, but another run's
    run = tmp_path / "run"
    checkpoint = saved_run(run)
    state = load_training_state(checkpoint.path)
    if name == "/elsewhere":
        name = str(tmp_path / "elsewhere" / state["replay_buffer"])
    torch_save({**state, "replay_buffer": name}, checkpoint.path)
    with pytest.raises((UnsafeDataError, CheckpointError), match=str(checkpoint.path.parent)):
        checkpoint.load(filled_buffer(), progress=Progress())


def test_a_save_at_the_same_frames_keeps_the_named_buffer_until_the_new_one_is_named(tmp_path):
    checkpoint = saved_run(tmp_path)
    first = checkpoint.peek()["replay_buffer"]
    other = filled_buffer()
    other.extend(TensorDict(observation=torch.full((8, 1), -1.0), td_error=torch.rand(8),
                            batch_size=[8]))
    checkpoint.save(other, 64, progress=Progress(frames=64))
    second = checkpoint.peek()["replay_buffer"]
    assert second != first and not (tmp_path / first).exists()
    loaded = make_replay_buffer(capacity=256, batch_size=8)
    checkpoint.load(loaded, progress=Progress())
    assert len(loaded) == 72


def test_clean_removes_what_a_killed_save_left_and_keeps_the_named_pair(tmp_path):
    checkpoint = saved_run(tmp_path)
    named = checkpoint.peek()["replay_buffer"]
    (tmp_path / ".replay_buffer_128.partial").mkdir()
    (tmp_path / "replay_buffer_128").mkdir()
    (tmp_path / ".checkpoint.x1y2.tmp.pt").write_bytes(b"half")
    checkpoint.clean()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt", named]


# A child that loads the run's checkpoint (checking the buffer and the parts are the ones saved)
# and then saves again and again at the same frame count, as the recipe's re-save does.
RESAVER = """
import sys, torch
from pathlib import Path
from tensordict import TensorDict
from atnet_rl.agents import Progress, TrainingCheckpoint
from atnet_rl.replay import make_replay_buffer

run, rows = Path(sys.argv[1]), 2000
checkpoint = TrainingCheckpoint(run)
weights = {"w": torch.arange(2_000_000, dtype=torch.float32)}  # a slow checkpoint write
if checkpoint.exists():
    checkpoint.clean()
    buffer = make_replay_buffer(capacity=rows, batch_size=8)
    progress = Progress()
    state = checkpoint.load(buffer, progress=progress)
    assert len(buffer) == rows and progress.frames == 80, (len(buffer), progress.frames)
    assert torch.equal(buffer[:rows]["observation"].squeeze(-1), torch.arange(rows) * 1.0)
    assert torch.equal(state["weights"]["w"], weights["w"])
    leftovers = sorted(p.name for p in run.iterdir())
    assert leftovers == ["checkpoint.pt", state["replay_buffer"]], leftovers
buffer = make_replay_buffer(capacity=rows, batch_size=8)
buffer.extend(TensorDict(observation=torch.arange(rows, dtype=torch.float32).unsqueeze(-1),
                         td_error=torch.rand(rows), batch_size=[rows]))
print("loaded", flush=True)
while True:
    checkpoint.save(buffer, 80, progress=Progress(frames=80), weights=weights)
"""


def test_a_resave_killed_at_random_instants_always_leaves_a_checkpoint_that_loads(tmp_path):
    """SIGKILL while the same-frame save runs, then load: the named buffer must be there."""
    rng = random.Random(0)
    for kill in range(10):
        child = zygote().start(["-c", RESAVER, tmp_path])
        # "loaded" on a line of its own (TorchRL logs to stdout too), or the child's end
        while "loaded\n" not in child.out.read_text().splitlines(keepends=True) \
                and child.poll() is None:
            time.sleep(0.005)
        if child.poll() is not None:
            pytest.fail(f"after kill {kill}, the checkpoint did not load: "
                        + child.wait().stderr[-2000:])
        deadline = time.monotonic() + 60
        while not (tmp_path / "checkpoint.pt").is_file() and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.4))
        child.kill()
        assert child.wait().returncode == -signal.SIGKILL
    last = zygote().run(["-c", RESAVER.replace("while True:", "if False:"), tmp_path])
    assert last.returncode == 0, last.stderr[-2000:]
