"""tests/forked.py: a forked run ends as python would end the same script, and sees nothing of
an earlier run."""

import signal
import time

from forked import zygote


def test_a_run_ends_with_pythons_status_output_and_traceback(tmp_path):
    assert zygote().run(["-c", "import sys; print('hi'); sys.exit(3)"]).returncode == 3
    done = zygote().run(["-c", "import sys; print(sys.argv[1:]); raise ValueError('no')", "a"])
    assert (done.returncode, done.stdout) == (1, "['a']\n")
    assert done.stderr.startswith("Traceback") and done.stderr.endswith("ValueError: no\n")
    stopped = zygote().run(["-c", "raise SystemExit('a message')"])
    assert (stopped.returncode, stopped.stderr) == (1, "a message\n")
    script = tmp_path / "script.py"
    script.write_text("import os, sys\nprint(__name__, os.getcwd(), os.environ['X'], sys.argv)\n")
    ran = zygote().run([script, "b"], cwd=tmp_path, env={"X": "y"})
    assert ran.stdout == f"__main__ {tmp_path} y {[str(script), 'b']}\n"


def test_atexit_handlers_run_and_threads_are_joined_before_the_end():
    code = ("import atexit, threading, time\n"
            "atexit.register(print, 'atexit')\n"
            "threading.Thread(target=lambda: (time.sleep(0.2), print('thread'))).start()\n")
    assert zygote().run(["-c", code]).stdout == "thread\natexit\n"


def test_a_run_starts_from_the_zygotes_state_not_the_last_runs():
    marked = "import torch; torch.marked_by_a_run = 1"
    assert zygote().run(["-c", marked]).returncode == 0
    assert zygote().run(["-c", "import torch; assert not hasattr(torch, 'marked_by_a_run')"]
                        ).returncode == 0


def test_a_run_can_be_killed_and_a_run_past_its_timeout_is():
    sleeper = zygote().start(["-c", "import time; time.sleep(60)"])
    assert sleeper.poll() is None
    sleeper.kill()
    assert sleeper.wait().returncode == -signal.SIGKILL
    sleeper.kill()  # ended: nothing is signalled
    start = time.monotonic()
    assert zygote().run(["-c", "import time; time.sleep(60)"], timeout=0.5).returncode \
        == -signal.SIGKILL
    assert time.monotonic() - start < 30
