"""Script runs in processes forked from one that has imported torch: a process each, ~4 s less.

A test that runs ``recipes/ddpg_pour.py`` wants what a user's ``python recipes/ddpg_pour.py ...``
gives: a process of its own, with its exit status, its stdout and stderr, its files and its
child processes, which a signal can kill. A fresh interpreter spends about 4 s of CPU importing
torch, tensordict and torchrl before the script's first line, more than a tiny run's own work, and
the suite runs dozens. So a *zygote* process imports them once, and each run is a fork of it that
runs the script as ``__main__`` (``runpy``) and exits as the interpreter would (a traceback and
status 1 on an exception, the status of ``SystemExit``, atexit handlers, non-daemon threads
joined). Every run starts from the zygote's state, not from an earlier run's. The tests whose
claim is about a fresh interpreter (a planted pickle never runs in it, the umask a module reads
at import) start one with ``subprocess`` instead.

The zygote only imports before it forks (no torch thread pool, which a fork would not carry, is
started by then) and writes nothing of its own to the child's stdout: requests come on its stdin
and replies go out on the stdout it had at start, one JSON line each, while its fd 1 points at
its stderr. ``tests/test_forked.py`` checks the ends, the isolation and the kills.

Examples:
    >>> with Zygote() as zygote:
    ...     done = zygote.run(["-c", "import sys; print('hi'); sys.exit(3)"])
    >>> done.returncode, done.stdout
    (3, 'hi\\n')
"""

from __future__ import annotations

import atexit
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

# What a test's run gets: no wandb, no TorchRL warnings (read once, when torchrl is imported).
ENV = {**os.environ, "WANDB_MODE": "disabled", "RL_WARNINGS": "False"}
PRELOAD = ("torch", "tensordict", "torchrl", "matplotlib.pyplot", "atnet_rl.agents",
           "atnet_rl.ddpg_recipe.stages", "atnet_rl.ddpg_recipe.report", "envs")


@dataclass
class Finished:
    """What :class:`subprocess.CompletedProcess` holds of a run."""

    returncode: int
    stdout: str
    stderr: str


@dataclass
class Forked:
    """A run under way: its ``pid`` (signal it as any process), :meth:`wait` for its end."""

    zygote: Zygote
    pid: int
    out: Path
    err: Path

    def wait(self, timeout: float = 600.0) -> Finished:
        reply = self.zygote.ask({"wait": self.pid, "timeout": timeout})
        return Finished(reply["returncode"], self.out.read_text(), self.err.read_text())

    def poll(self) -> int | None:
        return self.zygote.ask({"poll": self.pid})["returncode"]

    def kill(self) -> None:
        """SIGKILL, unless it has ended (its pid may be another process's by then)."""
        if self.poll() is None:
            os.kill(self.pid, signal.SIGKILL)


class Zygote:
    """The client side: starts ``python tests/forked.py`` (the zygote) and asks it for runs."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        self.process = subprocess.Popen([sys.executable, __file__], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, env=env, text=True)
        self.logs = Path(tempfile.mkdtemp(prefix="forked_"))
        self.count = 0
        self.ask({"ready": True})

    def ask(self, request: dict) -> dict:
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"the zygote ended (status {self.process.wait()})")
        return json.loads(line)

    def start(self, argv: Sequence[str], cwd: str | os.PathLike | None = None,
              env: dict[str, str] | None = None) -> Forked:
        """``python *argv`` as a fork: ``argv[0]`` a script or ``-c``, the rest its arguments."""
        self.count += 1
        out, err = self.logs / f"{self.count}.out", self.logs / f"{self.count}.err"
        reply = self.ask({"argv": list(map(str, argv)), "cwd": str(cwd or os.getcwd()),
                          "env": env or {}, "out": str(out), "err": str(err)})
        return Forked(self, reply["pid"], out, err)

    def run(self, argv: Sequence[str], cwd: str | os.PathLike | None = None,
            env: dict[str, str] | None = None, timeout: float = 600.0) -> Finished:
        return self.start(argv, cwd, env).wait(timeout)

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=60)

    def __enter__(self) -> Zygote:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_ZYGOTE: Zygote | None = None


def zygote() -> Zygote:
    """This process's zygote (one per test worker), started with :data:`ENV` at the first call
    and ended when the process ends."""
    global _ZYGOTE
    if _ZYGOTE is None:
        _ZYGOTE = Zygote(ENV)
        atexit.register(_ZYGOTE.close)
    return _ZYGOTE


def _status(pid: int, block: bool, ended: dict[int, int]) -> int | None:
    """``pid``'s exit status as subprocess gives it (``-signal`` if killed), None while it runs;
    kept in ``ended`` once reaped, so that a poll and a later wait both answer."""
    if pid not in ended:
        done, status = os.waitpid(pid, 0 if block else os.WNOHANG)
        if not done:
            return None
        ended[pid] = os.waitstatus_to_exitcode(status)
    return ended[pid]


def _child(request: dict) -> None:
    """In the fork: the request's files as fds 0-2, its directory and environment, then the
    script (or ``-c`` code) as ``__main__``, raising what it raises."""
    import runpy

    for fd, path, flags in ((0, os.devnull, os.O_RDONLY),
                            (1, request["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                            (2, request["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
        opened = os.open(path, flags, 0o644)
        os.dup2(opened, fd)
        os.close(opened)
    os.chdir(request["cwd"])
    os.environ.update(request["env"])
    argv = request["argv"]
    if argv[0] == "-c":
        sys.argv, sys.path[0] = ["-c", *argv[2:]], ""
        exec(compile(argv[1], "<string>", "exec"), {"__name__": "__main__"})
    else:
        sys.argv, sys.path[0] = list(argv), str(Path(argv[0]).resolve().parent)
        runpy.run_path(argv[0], run_name="__main__")
    raise SystemExit(0)


def _exit_as_python(request: dict) -> None:
    """:func:`_child`, then the end of an interpreter: the status of what it raised (a
    traceback and 1 for an exception), non-daemon threads joined, atexit handlers run, the
    standard streams flushed. Not the teardown of every module, which costs a second or two of
    torch's and changes nothing a run leaves."""
    import threading
    import traceback

    try:
        _child(request)
        code = 0
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 0 if stop.code is None else 1
        if not isinstance(stop.code, int | None):
            print(stop.code, file=sys.stderr)
    except BaseException:  # noqa: BLE001 -- reported as python reports it
        traceback.print_exc()
        code = 1
    threading._shutdown()
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def serve() -> None:
    """The zygote: imports :data:`PRELOAD`, then answers one JSON request per line of stdin."""
    import importlib

    replies = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)  # what an import prints must not land among the replies
    for name in PRELOAD:
        importlib.import_module(name)
    ended: dict[int, int] = {}
    for line in sys.stdin:
        request = json.loads(line)
        if "argv" in request:
            for path in (request["out"], request["err"]):  # there once the pid is known
                Path(path).write_bytes(b"")
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                os.close(replies.fileno())  # the client sees the zygote's end, not a run's
                _exit_as_python(request)
            reply = {"pid": pid}
        elif "wait" in request:
            pid, deadline = request["wait"], time.monotonic() + request["timeout"]
            code = _status(pid, False, ended)
            while code is None and time.monotonic() < deadline:
                time.sleep(0.01)
                code = _status(pid, False, ended)
            if code is None:  # past its timeout: killed, as subprocess.run's would be
                os.kill(pid, signal.SIGKILL)
                code = _status(pid, True, ended)
            reply = {"returncode": code}
        elif "poll" in request:
            reply = {"returncode": _status(request["poll"], False, ended)}
        else:
            reply = {"ready": True}
        replies.write(json.dumps(reply) + "\n")
        replies.flush()


if __name__ == "__main__":
    serve()
