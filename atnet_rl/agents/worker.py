"""A spawned process that answers the learner's requests one at a time.

The DDPG recipe's second and third processes are such workers: the background evaluation
(:mod:`atnet_rl.agents.background_eval`) and the pipelined collector
(:class:`~atnet_rl.agents.collectors.PipelinedCollector`). A worker builds what it serves from a
picklable factory in its own process, so nothing of the learner's process is shared but the
requests and the answers.

Failures reach the learner as errors that say where they happened: an exception in the worker
comes back with the worker's traceback, and a worker that dies (killed, out of memory) is named
with its exit code instead of leaving the learner waiting. A killed learner closes the queues'
other ends: the worker's next read fails and it ends.

Examples:
    >>> import functools, operator
    >>> worker = Worker(functools.partial(functools.partial, operator.mul, 3), "tripler")
    >>> worker.send(14)
    >>> worker.receive("the product")
    42
    >>> worker.close()
"""

from __future__ import annotations

import multiprocessing
import queue
import traceback
from collections.abc import Callable
from typing import Any

import torch

POLL_SECONDS = 1.0  # how often a waiting learner checks that the worker is still alive


def _serve(make_server: Callable[[], Callable[[Any], Any]], num_threads: int,
           requests: multiprocessing.Queue, answers: multiprocessing.Queue) -> None:
    """The worker's loop: one answer per request, until a ``None`` request."""
    try:
        if num_threads > 0:
            torch.set_num_threads(num_threads)
        server = make_server()
        while (request := requests.get()) is not None:
            answers.put(("done", server(request)))
    except BaseException:  # the learner re-raises it with this traceback
        answers.put(("error", traceback.format_exc()))


class Worker:
    """One spawned process running ``make_server()`` on each request :meth:`send` gives it.

    Args:
        make_server: a picklable factory, called once in the worker, of the function that
            answers a request (``request -> answer``). Spawning pickles the tensors it holds
            into shared memory, which the worker then shares with this process: give it copies
            of modules that this process goes on changing.
        name: what the errors call the process ("background evaluation", ...).
        num_threads: torch intra-op threads of the worker; 0: torch's default.
    """

    def __init__(self, make_server: Callable[[], Callable[[Any], Any]], name: str,
                 num_threads: int = 1) -> None:
        context = multiprocessing.get_context("spawn")  # a forked torch process can deadlock
        self.name = name
        self._requests, self._answers = context.Queue(), context.Queue()
        self._process = context.Process(
            target=_serve, name=name.replace(" ", "-"), daemon=True,
            args=(make_server, num_threads, self._requests, self._answers))
        self._process.start()

    def send(self, request: Any) -> None:
        """Queues ``request`` and returns at once (it is pickled in the background: pass
        tensors that nothing changes until the answer, copies of live weights)."""
        self._requests.put(request)

    def receive(self, during: str, hint: str = "") -> Any:
        """Waits for the answer to the oldest unanswered request.

        Args:
            during: what the request was, for the errors ("the evaluation at 80 frames").
            hint: a sentence added when the worker died (how to do without it).

        Raises:
            RuntimeError: the request raised in the worker (its traceback in the message), or
                the worker died.
        """
        while True:
            try:
                status, answer = self._answers.get(timeout=POLL_SECONDS)
                break
            except queue.Empty:
                if not self._process.is_alive():
                    raise RuntimeError(
                        f"the {self.name} process died (exit code {self._process.exitcode}) "
                        f"during {during}" + (f"; {hint}" if hint else "")) from None
        if status == "error":
            raise RuntimeError(f"{during} failed in the {self.name} process:\n{answer}")
        return answer

    def close(self) -> None:
        """Stops the worker; unanswered requests are dropped."""
        if self._process.is_alive():
            self._requests.put(None)
            self._process.join(timeout=30)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
