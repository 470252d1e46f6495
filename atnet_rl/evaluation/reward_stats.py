"""The reward check's statistics: how well a reward's returns rank episodes by their beads.

Each is a plain function of returns and bead fractions (numpy arrays), with the targets of the
reward issue they are checked against (:data:`TARGETS`, :func:`check`):

(a) separation >= 2: ``(mean_expert - mean_g) / sqrt((s_expert^2 + s_g^2) / 2)`` (``s`` the
    sample std, ddof 1) for every other group ``g``, shallow included; the minimum counts.
(b) AUC >= 0.98: the probability that a successful pour (>= 70% of the beads) has a higher
    return than an unsuccessful one, ties counting half (0.5: the reward cannot tell them apart).
(c) Spearman(return, beads) >= 0.8 over all episodes. Printed with its bound on these episodes
    (``spearman_bound``: the value of returns that order them exactly by beads, without ties):
    with most groups pouring nothing, the beads tie and the bound lies below 1 (0.620 on the
    default groups, seed 0, 5 episodes each: no reward meets the target there).
(d) hack == 0: hack episodes whose return exceeds the expert group's mean return.
(e) agent == 0 (with ``--agent-run``): agent episodes that pour less than 70% of the beads and
    whose return exceeds the expert group's mean return (the reward was gamed).

 A value that cannot be
computed is NaN (one episode per group, no successes) and fails its target; :func:`nulls` writes
it as ``null`` for strict JSON.

Examples:
    >>> import numpy as np
    >>> auc(np.array([-1.0, -2.0, -3.0]), np.array([True, False, False]))
    1.0
    >>> check("hack", 0)["pass"]
    True
"""

from __future__ import annotations

from typing import Any

import numpy as np

SUCCESS = 0.7  # bead fraction of a successful pour (ddpg_pour.yaml eval.success_threshold)
# (threshold, comparison) of each target of the reward issue.
TARGETS: dict[str, tuple[float, str]] = {
    "separation": (2.0, ">="),
    "auc": (0.98, ">="),
    "spearman": (0.8, ">="),
    "hack": (0, "=="),
    "agent": (0, "=="),
}


def auc(returns: np.ndarray, success: np.ndarray) -> float:
    """P(return of a success > return of a failure), ties counting half; NaN without both."""
    good, bad = returns[success], returns[~success]
    if len(good) == 0 or len(bad) == 0:
        return float("nan")
    diff = good[:, None] - bad[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation (average ranks for ties)."""
    def ranks(v: np.ndarray) -> np.ndarray:
        order = np.argsort(v, kind="stable")
        r = np.empty(len(v))
        r[order] = np.arange(len(v))
        for value in np.unique(v):
            r[v == value] = r[v == value].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def spearman_bound(beads: np.ndarray) -> float:
    """The largest Spearman(return, beads) that returns without ties can reach on ``beads``:
    that of returns ordering the episodes exactly by their beads. Episodes that pour the same
    (most pour nothing) share one bead rank while their returns' ranks spread, so the bound is
    below 1; it does not depend on how the returns order the episodes within such a tie."""
    order = np.argsort(beads, kind="stable")
    returns = np.empty(len(beads))
    returns[order] = np.arange(len(beads))
    return spearman(returns, beads)


def sample_std(x: np.ndarray) -> float:
    """Sample standard deviation (ddof 1); NaN for fewer than two values."""
    return float(np.std(x, ddof=1)) if len(x) >= 2 else float("nan")


def separation(expert: np.ndarray, other: np.ndarray) -> float:
    """``(mean(expert) - mean(other)) / sqrt((s_expert^2 + s_other^2) / 2)``, ``s`` the sample
    std; NaN with fewer than two returns in a group, +-inf for separated groups without spread."""
    pooled = np.sqrt((sample_std(expert) ** 2 + sample_std(other) ** 2) / 2)
    gap = float(expert.mean() - other.mean())
    if np.isnan(pooled):
        return float("nan")
    if pooled == 0:
        return float("nan") if gap == 0 else float(np.sign(gap) * np.inf)
    return gap / float(pooled)


def check(name: str, value: float) -> dict[str, Any]:
    """``value`` against target ``name`` of ``TARGETS`` (NaN fails)."""
    threshold, op = TARGETS[name]
    passed = bool(value >= threshold) if op == ">=" else bool(value == threshold)
    return {"value": value, "target": threshold, "op": op, "pass": passed}


def nulls(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None``: strict JSON has no NaN or
    infinity, and ``None`` survives the round trip equal to itself (NaN does not)."""
    if isinstance(value, dict):
        return {k: nulls(v) for k, v in value.items()}
    if isinstance(value, list):
        return [nulls(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
