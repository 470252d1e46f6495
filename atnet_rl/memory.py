"""Peak memory of this process and its children, for run summaries and benchmarks.

Examples:
    >>> peak = peak_memory_bytes()
    >>> sorted(peak), peak["self"] > 0
    (['largest_child', 'self'], True)
"""

from __future__ import annotations

import resource
import sys


def peak_memory_bytes() -> dict[str, int]:
    """Peak resident set size of this process and of its finished children, in bytes.

    ``ru_maxrss`` is in kilobytes on Linux and in bytes on macOS. The children's figure is the
    largest single child (``RUSAGE_CHILDREN`` reports the maximum, not the sum), e.g. a demo
    recording worker or an env worker that has exited.
    """
    scale = 1 if sys.platform == "darwin" else 1024
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * scale
    return {"self": int(own), "largest_child": int(children)}
