"""atnet_rl.files: every writer replaces the whole file or leaves the old one."""

import json
import os
import subprocess
import sys

import pytest
import torch
from forked import zygote

from atnet_rl.files import (
    atomic_open,
    atomic_path,
    remove_temp_files,
    torch_save,
    write_bytes,
    write_json,
    write_text,
)


def test_writers_make_parents_and_write_exact_contents(tmp_path):
    assert write_text(tmp_path / "a" / "t.txt", "héllo\n").read_text(encoding="utf-8") == "héllo\n"
    assert write_bytes(tmp_path / "b.bin", b"\x00\xff").read_bytes() == b"\x00\xff"
    path = write_json(tmp_path / "c.json", {"x": [1, 2]}, indent=None)
    assert path.read_text() == '{"x": [1, 2]}\n'
    assert json.loads(write_json(tmp_path / "d.json", {"p": tmp_path}, default=str).read_text()) \
        == {"p": str(tmp_path)}
    torch_save({"w": torch.arange(3)}, tmp_path / "e.pt")
    assert torch.equal(torch.load(tmp_path / "e.pt", weights_only=True)["w"], torch.arange(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b.bin", "c.json", "d.json", "e.pt"]


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temp_file(tmp_path):
    path = write_text(tmp_path / "report.md", "old\n")
    with pytest.raises(RuntimeError, match="disk full"), atomic_open(path) as handle:
        handle.write("half of the new")
        raise RuntimeError("disk full")
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["report.md"]
    with pytest.raises(TypeError):
        write_json(path, {"not json": object()})
    assert path.read_text() == "old\n" and len(list(tmp_path.iterdir())) == 1


def test_atomic_path_keeps_the_extension_for_format_sniffing_writers(tmp_path):
    with atomic_path(tmp_path / "fig.png") as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".png") and tmp.exists()
        tmp.write_bytes(b"png")
    assert (tmp_path / "fig.png").read_bytes() == b"png" and not tmp.exists()


def test_atomic_open_refuses_append(tmp_path):
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb'"):
        with atomic_open(tmp_path / "x", "a"):
            pass
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077])
def test_files_get_the_mode_the_users_umask_gives(tmp_path, umask):
    """As open() would make them (mkstemp alone gives 0600, unreadable to a shared run's group)."""
    # a fresh interpreter, not a fork (tests/forked.py): atnet_rl.files reads the umask at import
    code = ("import sys; from atnet_rl.files import torch_save, write_text; "
            "write_text(sys.argv[1] + '/a.txt', 'x'); torch_save({}, sys.argv[1] + '/b.pt'); "
            "open(sys.argv[1] + '/plain', 'w').close()")
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True,
                   preexec_fn=lambda: os.umask(umask))
    modes = {p.name: p.stat().st_mode & 0o777 for p in tmp_path.iterdir()}
    assert modes == {"a.txt": 0o666 & ~umask, "b.pt": 0o666 & ~umask, "plain": 0o666 & ~umask}


def test_a_write_killed_midway_leaves_a_temp_file_the_next_start_removes(tmp_path):
    write_text(tmp_path / "eval.json", "old\n")
    code = ("import os, sys; from atnet_rl.files import atomic_open\n"
            "with atomic_open(sys.argv[1] + '/eval.json') as f:\n"
            "    f.write('half'); f.flush(); os._exit(9)")
    killed = zygote().run(["-c", code, tmp_path])
    assert killed.returncode == 9
    left = [p for p in tmp_path.iterdir() if p.name != "eval.json"]
    assert len(left) == 1 and (tmp_path / "eval.json").read_text() == "old\n"
    (tmp_path / ".hidden_config").write_text("not a temp file")
    assert remove_temp_files(tmp_path) == left
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hidden_config", "eval.json"]
